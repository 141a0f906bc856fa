"""``python scripts/benchmark [options]`` (``make bench``): run the benchmark (see ``benchmark``)."""

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # scripts/

from pinn_jax.runtime import configure_or_exit  # noqa: E402

configure_or_exit()  # the entry points' settings (one XLA thread, synchronous dispatch)

from benchmark import main  # noqa: E402

raise SystemExit(main())
