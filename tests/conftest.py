"""Tests run tiny networks: one torch thread each (several threads slow them down badly on 2 shared cores)."""

import torch

torch.set_num_threads(1)
