"""``python -m hevoc``: the command line (:func:`hevoc.cli.main`), as the ``hevoc`` script."""

import sys

try:
    from .cli import main
except KeyboardInterrupt:  # Ctrl-C while the modules load: one line too
    print("hevoc: interrupted", file=sys.stderr)
    sys.exit(130)

sys.exit(main())
