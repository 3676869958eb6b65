"""Evaluation of data-collection policies (docs/architecture.md, "Evaluation")."""
