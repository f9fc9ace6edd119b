"""The dense-prior backends, one module each; `nerfvo_method/dense/registry.py` lists them."""
