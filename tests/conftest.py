"""Shared test configuration: CPU-sized scenes and a few tiny shaders."""

import os
import sys


sys.path.insert(0, os.path.dirname(__file__))  # tests/reference.py, tests/gl_reference.py
os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("JAXSHADE_NO_CACHE", "1")  # tests stay hermetic: no on-disk XLA cache
