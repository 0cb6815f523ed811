"""wheelleg firmware: the per-leg controller written like MCU code.

Sees only `hal/` and its own parameters (`firmware/params.toml`); never imports `plant` or `tools`.
"""
