from agents.kernel_cache import configure as _configure_kernel_cache

_configure_kernel_cache()  # before any compiled kernel is defined (agents/kernel_cache.py)
