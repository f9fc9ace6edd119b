"""A CPU multi-resolution hash encoding with nerfstudio's parameters and outputs (a C++ extension, torch fallback)."""
