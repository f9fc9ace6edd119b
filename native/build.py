"""`python -m native.build`: compiles the project's C++ extensions now (the install runs it), so that the first run
does not; exits 1 if any did not build (each then falls back to its torch code)."""

import sys


def main() -> int:
    from nerfvo_method.dense.mvs import EXTENSION as plane_sweep
    from nerfvo_method.hashgrid.extension import EXTENSION as hashgrid
    from tracker.lucas_kanade import EXTENSION as lucas_kanade
    from tracker.native_kernels import EXTENSION as tracker_kernels

    failed = 0
    for extension in (hashgrid, tracker_kernels, lucas_kanade, plane_sweep):
        module = extension.load(verbose=False)
        if module is None:
            print(f"nerfvo: the {extension.what} did not build; its torch code will run instead", file=sys.stderr)
            failed += 1
        else:
            print(f"nerfvo: {extension.what} built ({module.__file__})")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
