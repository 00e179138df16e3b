"""Command-line parsing shared by the executables: a bad flag is one line and exit code 2."""
from __future__ import annotations

import argparse
import sys


class OneLineParser(argparse.ArgumentParser):
    """argparse, but a usage error prints ``prog: error: message`` alone (no usage block)."""

    def error(self, message: str) -> None:
        print(f'{self.prog}: error: {message}', file=sys.stderr)
        sys.exit(2)
