"""Celebi: causality-guided soil excavation and levelling with a differentiable granular simulator."""

import os

__version__ = "0.1.0"

# Taichi prints its version banner to stdout on import: a command whose stdout is data (the agents'
# --print-config JSON) would carry it whenever its imports reach Taichi. ENABLE_TAICHI_HEADER_PRINT=1
# shows it again.
os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "0")
