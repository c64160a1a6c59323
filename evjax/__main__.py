"""``python -m evjax``: the command line of :mod:`evjax.cli`."""

from evjax.cli import main

if __name__ == "__main__":
    raise SystemExit(main())
