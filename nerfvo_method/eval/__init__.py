"""`nerfvo-eval`: the paper's evaluation protocol (section V-C) on a finished run."""
