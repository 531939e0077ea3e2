"""The one top-level error handler of DexFruit's console scripts.

A user who types a wrong path should read one line naming the culprit, not a traceback.
Errors the code raises on purpose (bad values, missing or unreadable files, input
FruitSplat cannot use) print their message; anything else is a bug and says so. Either
way ``DEXFRUIT_DEBUG=1`` shows the traceback instead.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable

DEBUG_ENV = "DEXFRUIT_DEBUG"


def run_command(
    func: Callable[[argparse.Namespace], int],
    args: argparse.Namespace,
    prog: str,
    expected: tuple[type[BaseException], ...] = (),
) -> int:
    """``func(args)``; an error becomes ``prog: error: ...`` on stderr and exit code 2
    (interrupted: 130), unless ``DEXFRUIT_DEBUG`` is set."""
    try:
        return func(args)
    except KeyboardInterrupt:
        if os.environ.get(DEBUG_ENV):
            raise
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    except (ValueError, OSError, *expected) as err:
        if os.environ.get(DEBUG_ENV):
            raise
        print(f"{prog}: error: {err}", file=sys.stderr)
        return 2
    except Exception as err:
        if os.environ.get(DEBUG_ENV):
            raise
        print(
            f"{prog}: error: unexpected {type(err).__name__}: {err} (a bug: please report it "
            f"with the traceback that {DEBUG_ENV}=1 shows)",
            file=sys.stderr,
        )
        return 2
