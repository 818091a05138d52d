"""``python -m pileimg``: the command line, as the ``pileimg`` script runs it."""

from pileimg.cli import run

__all__: list[str] = []

if __name__ == "__main__":
    run()
