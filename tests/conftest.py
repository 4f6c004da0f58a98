"""Suite-wide test settings."""

import torch

# One intra-op thread: the suite runs on 2 shared cores, where torch's default thread pool spends
# more time contending than computing (a Gaussian-fusion test took 70 s with it, 5 s without),
# and a single thread keeps float reductions in one order for the exactness tests.
torch.set_num_threads(1)
