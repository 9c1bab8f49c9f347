"""``python -m sb3_hlsl ...``: the same command line as the ``sb3-hlsl`` console script."""

import sys

from sb3_hlsl.cli import main

if __name__ == "__main__":
    sys.exit(main())
