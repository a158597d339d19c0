"""The README's example runs as written."""

import re
from pathlib import Path

README = Path(__file__).parent.parent / "README.md"


def test_readme_python_example_runs():
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    assert blocks
    namespace: dict = {}
    exec(compile(blocks[0], "README.md", "exec"), namespace)
    res = namespace["res"]
    assert res.mean_uncertainty[-1] <= 0.05


def test_readme_has_exactly_two_setup_commands():
    text = README.read_text()
    setup = text.split("## Set up")[1].split("##")[0]
    commands = re.findall(r"```bash\n(.*?)```", setup, flags=re.S)
    assert len(commands) == 2
    assert commands[1].strip() == 'pip install ".[test]" && python -m pytest -q'
    ci = (README.parent / ".ci" / "run").read_text()
    assert 'pip install --quiet ".[test]"' in ci and "python -m pytest -q" in ci
