import torch as th

# Re-exported for the test modules that still import them from here; new code imports ``tests.helpers``
# (conftest.py is pytest's plugin file, not a module to import).
from tests.helpers import TINY, TINY_POLICY_KWARGS, flatten, tiny_kwargs  # noqa: F401

# Tiny networks gain nothing from intra-op threads, and two processes spinning OpenMP threads on the 2-core CI
# machine slow each other down by an order of magnitude (LayerNorm especially).
th.set_num_threads(1)
