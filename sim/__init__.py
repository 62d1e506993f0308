import agents  # noqa: F401  (configures numba's cache before any kernel here is defined: agents/kernel_cache.py)
