"""`python -m jaxnav ...`: the same as the `jaxnav` console script."""

from jaxnav.cli import main

if __name__ == "__main__":
    raise SystemExit(main())
