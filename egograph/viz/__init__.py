"""Rerun logging."""
