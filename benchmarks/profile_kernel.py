"""Where the kernel's time goes: by compiled function when it runs, by function and
numba pass when it compiles.

    python benchmarks/profile_kernel.py run [--case g] [--calls 200] [--threads 1]
        [--annotate NAME]
    python benchmarks/profile_kernel.py compile

``run`` profiles ``--calls`` passes of one of ``benchmarks/versions.py``'s cases (``g``
1000 Gaussian agents, ``l`` the Lloyd step, ``q`` 32 Quadratic agents, ``s`` the 100²
search pass, ``3`` the 3-D pass), once the case is compiled, with ``perf record -e
cpu-clock`` (Linux perf on the PATH; the software clock needs no hardware counters,
which virtual machines often lack), then gives each sample to the compiled function it
fell in, by the addresses numba gives: the shares of the sweep, of each leaf, of
numba's reference counting (``NRT_*``), of Python and of the libraries. With
``--annotate NAME`` it also prints, for that compiled function, the windows of 64
instructions that took the most samples (``objdump`` disassembles the function's
bytes, read from memory).

``compile`` compiles the kernel into an empty numba cache, in this process (no second
process), and prints numba's own record of each compilation (``pipeline_times``): the
seconds of each function (a caller's include those of the callees it compiled while
inferring its types) and of each pass, summed over the functions. What a machine's
first run pays, where ``gvsearch bench --startup`` only gives the total.

Both print medians of nothing: one run of a noisy machine; repeat them and compare
shares, not seconds.
"""

from __future__ import annotations

import argparse
import bisect
import collections
import ctypes
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent

# Bytes read for --annotate: more than the largest compiled function (the sweep's code
# is about 40 kB). A function's samples and code stop at the next compiled function's
# start (small leaves lie a page or two apart).
_CODE_BYTES = 1 << 17


def _kernel_functions() -> list:
    """The kernel's dispatchers: the sweep, _finish and the leaves."""
    from gvsearch.core import _numba_kernel as kernel

    return [kernel._sweep, kernel._finish] + [leaf for leaf, _, _ in kernel._leaf_types()]


def _addresses() -> dict[str, int]:
    """Where each compiled function of the kernel, and numba's reference counting,
    starts in this process's memory."""
    from numba.core.runtime.nrt import rtsys

    found = {}
    for dispatcher in _kernel_functions():
        for cres in dispatcher.overloads.values():
            name = cres.fndesc.llvm_func_name
            found[dispatcher.__name__] = cres.library.get_pointer_to_function(name)
    # (NRT_MemInfo_call_dtor is C code of numba's, not the JIT's: perf names its library.)
    for name in ("NRT_incref", "NRT_decref"):
        found[name] = rtsys.library.get_pointer_to_function(name)
    return {name: a for name, a in found.items() if a}


def _child(args: argparse.Namespace) -> None:
    # Run under perf by `run`: the passes, then the addresses and the code for the parent.
    import numba

    sys.path.insert(0, str(ROOT / "src"))
    sys.path.insert(0, str(HERE))
    from versions import _cases

    try:
        numba.set_num_threads(args.threads)
    except ValueError as exc:
        raise SystemExit(f"--threads: {exc}") from None
    fn = _cases("gvsearch")[args.case]
    fn()  # compiled or loaded, before the passes that count
    addresses = _addresses()
    if args.annotate and args.annotate not in addresses:
        known = ", ".join(sorted(addresses))
        raise SystemExit(f"--annotate: no compiled function {args.annotate!r} (of {known})")
    # The parent attaches perf now, and stops it once the passes are done: the samples
    # are the passes' alone, not this process's exit (its garbage collection).
    print("ready", flush=True)
    sys.stdin.readline()
    t = time.perf_counter()
    for _ in range(args.calls):
        fn()
    per_call = (time.perf_counter() - t) / args.calls
    print("done", flush=True)
    sys.stdin.readline()
    code = {}
    if args.annotate:
        start = addresses[args.annotate]
        code = {"start": start, "hex": ctypes.string_at(start, _CODE_BYTES).hex()}
    found = {"per_call": per_call, "at": addresses, "code": code}
    Path(args.child_out).write_text(json.dumps(found))


def _samples(data: Path) -> list[tuple[int, str]]:
    """(address, shared object) of every sample in perf's file."""
    done = subprocess.run(
        ["perf", "script", "-i", str(data), "-F", "ip,dso"], capture_output=True, text=True
    )
    if done.returncode != 0:
        raise SystemExit(f"perf script failed: {done.stderr.strip()}")
    out = []
    for line in done.stdout.splitlines():
        parts = line.split()
        if len(parts) >= 2:
            out.append((int(parts[0], 16), parts[1].strip("()")))
    return out


def _annotate(samples: list[tuple[int, str]], code: dict, name: str, end: int) -> None:
    """The windows of 64 instructions of ``code`` (up to ``end``) with the most samples."""
    start = code["start"]
    with tempfile.NamedTemporaryFile(suffix=".bin") as raw:
        raw.write(bytes.fromhex(code["hex"]))
        raw.flush()
        asm = subprocess.run(
            ["objdump", "-D", "-b", "binary", "-mi386:x86-64", f"--adjust-vma={start}", raw.name],
            capture_output=True, text=True, check=True,
        ).stdout  # fmt: skip
    lines = []
    for line in asm.splitlines():
        m = re.match(r"\s*([0-9a-f]+):\s+(?:[0-9a-f]{2} )+\s*(.*)", line)
        if m:
            if int(m.group(1), 16) < end:
                lines.append((int(m.group(1), 16), m.group(2)))
    hits = collections.Counter(ip for ip, _ in samples if start <= ip < end)
    total = sum(hits.values())
    if not total:
        print(f"\nno samples in {name}")
        return
    windows = []
    for i in range(0, len(lines), 16):
        window = lines[i : i + 64]
        windows.append((sum(hits[a] for a, _ in window), i))
    print(f"\n{name}: the hottest windows of 64 instructions ({total} samples)")
    shown: list[int] = []
    for count, i in sorted(windows, reverse=True):
        if len(shown) == 3 or not count:
            break
        if any(abs(i - j) < 64 for j in shown):
            continue
        shown.append(i)
        print(f"\n{100 * count / total:.1f} % at +{lines[i][0] - start:#x}")
        for a, text in lines[i : i + 64]:
            print(f"{hits[a]:6d}  +{a - start:<6x} {text}")


def _run(args: argparse.Namespace) -> None:
    if shutil.which("perf") is None:
        raise SystemExit("run needs Linux perf on the PATH (the linux-perf package)")
    if args.annotate and shutil.which("objdump") is None:
        raise SystemExit("--annotate needs objdump (binutils) on the PATH")
    with tempfile.TemporaryDirectory(prefix="gvsearch-profile-") as tmp:
        data, out = Path(tmp) / "perf.data", Path(tmp) / "child.json"
        child = [sys.executable, __file__, "run", "--case", args.case, "--child-out", str(out)]
        child += ["--calls", str(args.calls), "--threads", str(args.threads)]
        if args.annotate:
            child += ["--annotate", args.annotate]
        proc = subprocess.Popen(child, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        assert proc.stdin is not None and proc.stdout is not None
        if proc.stdout.readline().strip() != "ready":
            raise SystemExit(f"the profiled process failed (exit status {proc.wait()})")
        record = ["perf", "record", "-q", "-e", "cpu-clock", "-F", "2000", "-o", str(data)]
        perf = subprocess.Popen(record + ["-p", str(proc.pid)])
        time.sleep(0.5)  # perf attached
        proc.stdin.write("go\n")
        proc.stdin.flush()
        if proc.stdout.readline().strip() == "done":
            perf.send_signal(signal.SIGINT)  # before the child's exit
        recorded = perf.wait()
        try:
            proc.stdin.write("\n")
            proc.stdin.close()
        except BrokenPipeError:  # the child failed: its status says so
            pass
        status = proc.wait()
        if recorded not in (0, -signal.SIGINT):
            raise SystemExit(f"perf record failed (exit status {recorded})")
        if status != 0 or not out.exists():
            raise SystemExit(f"the profiled process failed (exit status {status})")
        found = json.loads(out.read_text())
        samples = _samples(data)
    starts = sorted((a, name) for name, a in found["at"].items())
    keys = [a for a, _ in starts]
    shares: collections.Counter[str] = collections.Counter()
    for ip, dso in samples:
        i = bisect.bisect_right(keys, ip) - 1
        # JIT code has no object file: perf names it by its map ("perf-PID.map") or
        # not at all. It belongs to the nearest compiled function below it.
        jit = Path(dso).name.startswith("perf-") or dso in ("unknown", "[unknown]")
        if jit and i >= 0 and ip - keys[i] < _CODE_BYTES:
            shares[starts[i][1]] += 1
        else:
            shares[Path(dso).name or "?"] += 1
    total = sum(shares.values())
    print(f"case {args.case}, {args.threads} thread(s): {found['per_call'] * 1e3:.3f} ms a pass")
    print(f"{total} samples\n")
    print("| where | share |\n|---|---|")
    for name, count in shares.most_common(16):
        print(f"| {name} | {100 * count / total:.1f} % |")
    if args.annotate:
        start = found["code"]["start"]
        end = min([a for a in keys if a > start] + [start + _CODE_BYTES])
        _annotate(samples, found["code"], args.annotate, end)


def _compile(args: argparse.Namespace) -> None:
    with tempfile.TemporaryDirectory(prefix="gvsearch-compile-") as cache:
        os.environ["NUMBA_CACHE_DIR"] = cache  # read when numba is first imported
        sys.path.insert(0, str(ROOT / "src"))
        import numpy as np

        import gvsearch as gv
        from gvsearch.core import config

        config.COMPILE_APART = False
        t = time.perf_counter()
        grid = gv.Grid.square(1.0, 8)
        team = [gv.GaussianSensor(0.8, 1.0), gv.QuadraticSensor()]
        gv.voronoi_pass(grid, np.array([[0.25, 0.25], [0.75, 0.5]]), team, grid.uniform())
        wall = time.perf_counter() - t
        by_function: collections.Counter[str] = collections.Counter()
        by_pass: collections.Counter[str] = collections.Counter()
        import numba

        from gvsearch.core import _numba_kernel as kernel

        top = {d.__name__ for d in _kernel_functions()}
        nested = 0.0  # compiled while a caller's types were inferred
        for value in vars(kernel).values():
            if not isinstance(value, numba.core.registry.CPUDispatcher):
                continue
            for cres in value.overloads.values():
                for passes in (cres.metadata or {}).get("pipeline_times", {}).values():
                    for name, times in passes.items():
                        seconds = times.init + times.run + times.finalize
                        by_function[value.__name__] += seconds
                        # Named "<index>_<pass>" in the pipeline's order.
                        by_pass[name.split("_", 1)[-1]] += seconds
                        nested += seconds if value.__name__ not in top else 0.0
        by_pass["nopython_type_inference"] -= nested
    print(f"first pass, compiled in this process: {wall:.2f} s\n")
    print("| function (with the callees it compiled) | s |\n|---|---|")
    for name, seconds in by_function.most_common(12):
        print(f"| {name} | {seconds:.2f} |")
    print("\n| numba pass (all functions, each counted once) | s |\n|---|---|")
    for name, seconds in by_pass.most_common(10):
        print(f"| {name} | {seconds:.2f} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="what", required=True)
    run = sub.add_parser("run", help="profile passes of a case with perf")
    run.add_argument("--case", default="g", choices=list("glqs3m"))
    run.add_argument("--calls", type=int, default=200, help="passes profiled")
    run.add_argument("--threads", type=int, default=1, help="numba threads of the pass")
    run.add_argument("--annotate", metavar="NAME", help="a compiled function to disassemble")
    # Set by `run` for the process it profiles: where that writes what it found.
    run.add_argument("--child-out", help=argparse.SUPPRESS)
    sub.add_parser("compile", help="compile the kernel afresh and time its compilation")
    args = ap.parse_args()
    if args.what == "compile":
        _compile(args)
        return
    if args.calls < 1 or args.threads < 1:
        ap.error(f"--calls and --threads must be 1 or more, not {args.calls}, {args.threads}")
    (_child if args.child_out else _run)(args)


if __name__ == "__main__":
    main()
