"""Reproduction of the paper: its printed numbers, the mismatch search and the report."""
