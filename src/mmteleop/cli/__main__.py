"""``python -m mmteleop.cli``: the same as the ``mmteleop`` script."""

import sys

from mmteleop.cli import main

sys.exit(main())
