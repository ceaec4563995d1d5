"""Scenario files: the dataclasses, parsing and the shipped catalogue of fleet runs."""
