"""How many CPU threads torch may use: one place to set it.

The models here are tiny, so one thread is fastest for single looks and the timing protocol
(GUIDE: one thread, after warm-up) requires it; training may use more.
"""

from __future__ import annotations


def set_torch_threads(threads: int = 1) -> None:
    """Limit torch's intra-op thread pool to ``threads`` (>= 1)."""
    import torch  # local: callers that never touch torch need not import it

    if threads < 1:
        raise ValueError(f"threads must be >= 1, got {threads}")
    torch.set_num_threads(threads)
