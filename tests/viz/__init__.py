"""Tests of egograph.viz (a package, so that its conftest is ``viz.conftest``
and does not shadow ``tests/conftest.py`` for ``from conftest import ...``)."""
