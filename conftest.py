"""pytest configuration: the repo root is importable (pytest puts this file's folder on sys.path),
and torch uses one thread, as the scripts do (tiny MLPs are fastest and steadiest that way)."""
import torch

torch.set_num_threads(1)
