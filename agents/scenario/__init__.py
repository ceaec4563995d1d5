"""Scenario files: the dataclasses, parsing, the ``[bases]`` table, and the catalogue of shipped
(``shipped/*.toml``) and generated (``chain:N``) fleet runs.

May import: ``cluster``, ``transport`` (its errors). Nothing else of ``agents``.
"""
