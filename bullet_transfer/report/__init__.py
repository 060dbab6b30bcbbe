"""Plotting helpers for the paper figures."""
