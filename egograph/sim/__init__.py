"""Egocentric sensor simulator."""
