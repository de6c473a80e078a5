"""Which memory layout each convolution trains in on this CPU.

Channels-last convolutions train faster on a CPU (oneDNN's blocked kernels), but oneDNN's 1x1
backward-weights kernel with a stride above 1 writes past its buffers, corrupting the heap and
crashing the process, when the input has more than one channel and fewer than the kernel's
channel block: 16 floats on AVX-512 (AMX machines use the same f32 kernels), 8 on AVX2 and older.
Measured with torch 2.13 on both (``ONEDNN_MAX_CPU_ISA=AVX2`` for the 8-block): every 1x1
stride-2 and stride-3 convolution with 2-12 input channels (AVX-512) or 2-6 (AVX2) aborted,
nothing else did, the plain (NCHW) layout and the forward pass never did.

So a network trains in channels-last except its at-risk convolutions, which run in the plain
layout: the rest keeps the fast path and no shape reaches the faulty kernel.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import torch
from torch import nn

#: oneDNN's f32 channel block (floats in a vector register) per CPU capability torch reports.
CHANNEL_BLOCK = {"AVX512": 16, "AVX2": 8}


def _cpu_flags() -> set[str]:
    try:
        with open("/proc/cpuinfo", encoding="ascii", errors="replace") as f:
            for line in f:
                if line.startswith("flags"):
                    return set(line.partition(":")[2].split())
    except OSError:
        pass
    return set()


def onednn_channel_block() -> int:
    """The f32 channel block of oneDNN's kernels on this CPU: 16 on AVX-512, 8 on AVX2.

    torch's reported capability can be lowered (``ATEN_CPU_CAPABILITY``) while oneDNN still runs
    AVX-512 kernels, so the CPU's own flags count too; any other CPU gets the widest block (the
    safe side: more convolutions in the plain layout)."""
    capability = torch.backends.cpu.get_cpu_capability()
    if capability.startswith("AVX512") or "avx512f" in _cpu_flags():
        return CHANNEL_BLOCK["AVX512"]
    return CHANNEL_BLOCK.get(capability, max(CHANNEL_BLOCK.values()))


def trains_channels_last(conv: nn.Conv2d, block: int) -> bool:
    """Whether ``conv``'s backward pass is safe in channels-last with oneDNN's channel ``block``."""
    pointwise_strided = tuple(conv.kernel_size) == (1, 1) and max(conv.stride) > 1
    return not (pointwise_strided and 1 < conv.in_channels < block)


def plain_layout_convolutions(model: nn.Module, block: int) -> list[str]:
    """Names of the convolutions of ``model`` that must train in the plain layout."""
    return [name for name, m in model.named_modules() if isinstance(m, nn.Conv2d) and not trains_channels_last(m, block)]


def _to_plain(_module, args):
    return (args[0].contiguous(),)


def _to_channels_last(_module, _args, output):
    return output.contiguous(memory_format=torch.channels_last)


@contextmanager
def training_layout(model: nn.Module, block: int | None = None) -> Iterator[list[str]]:
    """Train ``model`` in channels-last inside the block, but for its at-risk convolutions (their
    names are yielded): those take and give NCHW inside, channels-last outside.  Feed the model
    channels-last batches.  On leaving, the model is back in the plain layout, unhooked.  The
    weights and the function computed are the same in every layout."""
    plain = plain_layout_convolutions(model, onednn_channel_block() if block is None else int(block))
    model.to(memory_format=torch.channels_last)
    modules = dict(model.named_modules())
    hooks = []
    try:
        for name in plain:
            conv = modules[name]
            # Both operands plain: oneDNN takes channels-last if either of them is.
            conv.weight.data = conv.weight.data.clone(memory_format=torch.contiguous_format)
            hooks += [conv.register_forward_pre_hook(_to_plain), conv.register_forward_hook(_to_channels_last)]
        yield plain
    finally:
        for hook in hooks:
            hook.remove()
        model.to(memory_format=torch.contiguous_format)
