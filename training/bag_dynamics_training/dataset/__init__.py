"""Training data from dataset bags: decoded-episode cache and horizon samples."""
