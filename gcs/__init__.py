"""Formation-flight ground-station bridge (Liu, Xie, Ji, Aerospace 2024, 11(1), 1)."""

__version__ = "0.1.0"
