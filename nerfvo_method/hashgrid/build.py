"""`python -m nerfvo_method.hashgrid.build`: compiles the C++ hash encoding now (the install runs it), so that the
first training run does not."""

import sys

from nerfvo_method.hashgrid.extension import load_extension


def main() -> int:
    module = load_extension(verbose=False)
    if module is None:
        print("nerfvo: C++ hash encoding did not build; training will use nerfstudio's torch path", file=sys.stderr)
        return 1
    print(f"nerfvo: C++ hash encoding built ({module.__file__})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
