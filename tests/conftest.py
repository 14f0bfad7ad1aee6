"""Tests compile afresh: no persistent compilation cache shared with users' runs (`cli.use_compile_cache`)."""

import os

os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", "")
