"""Shared test set-up.

One torch thread: the suites' tensors are tiny, and with two OpenMP threads on a 2-core machine
whose other core is busy, small ops get 10-50x slower (threads spin waiting for each other).
"""

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")  # for subprocesses (CLI runs, notebook kernels)

import torch  # noqa: E402

torch.set_num_threads(1)
