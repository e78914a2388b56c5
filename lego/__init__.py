"""lego: LegoFormer (Yagubbayli et al.), reproduced and taught in notebooks."""

__version__ = "0.1.0"
