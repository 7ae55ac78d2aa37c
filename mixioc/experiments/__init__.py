"""Experiments: the sweep and search engine over any task, its records and its figures."""
