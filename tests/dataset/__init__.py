"""The dataset checks as a pytest suite (a package, so its conftest does not shadow tests/conftest.py)."""
