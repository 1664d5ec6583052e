"""`python -m jaxshade`: the command line (`jaxshade._cli.main`)."""

import sys

from ._cli import main


if __name__ == "__main__":  # importing this module (documentation tools do) runs nothing
    sys.exit(main())
