"""Evaluation of data-collection policies (DESIGN.md §8)."""
