"""Robustness at scale: sweep files, the batch simulator, the sweep runner and its report."""
