"""The paper's experiments (Section X): its figures and a table of its claims."""

from ._reproduce import CASES, CHOICES, Claim, paper_scenario, reproduce

__all__ = ["CASES", "CHOICES", "Claim", "paper_scenario", "reproduce"]
