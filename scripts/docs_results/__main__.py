"""``python scripts/docs_results [--check]``: write (or check) the docs' results pages."""

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # scripts/

from docs_results import main  # noqa: E402

raise SystemExit(main())
