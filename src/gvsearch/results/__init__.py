"""What a simulation records: :class:`SearchResult`, labelled arrays, netCDF."""

from ._result import SearchResult

__all__ = ["SearchResult"]
