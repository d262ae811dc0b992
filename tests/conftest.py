import torch as th

# Tiny networks gain nothing from intra-op threads, and two processes spinning OpenMP threads on the 2-core CI
# machine slow each other down by an order of magnitude (LayerNorm especially). Shared test helpers are in
# tests/helpers.py (conftest.py is pytest's plugin file, not a module to import).
th.set_num_threads(1)
