"""The scene encoder and the denoiser as ONNX Runtime sessions: the same graph, a fraction of eager torch's cost.

A plan is one encoder pass and 11-21 denoiser calls of ~75 tiny aten ops each; on a CPU eager torch spends
most of a call dispatching ops (3.7 ms a DiT call on the 2-core host), ONNX Runtime runs the exported graph of
the same call in ~1.5 ms. Numbers differ from torch's by float rounding (~3e-7 relative on x0), so this is the
default fast path, and the reference (`exact`) paths and `SUMO_BRIDGE_RUNTIME=torch` keep torch's own.

Only models loaded from a checkpoint file are exported (checkpoint.load stamps their digest): their weights
never change, so one exported graph per (weights, model code, torch version, input shapes) is cached on disk
and shared by every process. Without onnxruntime, or when an export fails, the torch path runs (one warning).
"""
from __future__ import annotations

import functools
import hashlib
import io
import os
import warnings
from pathlib import Path

import numpy as np
import torch
from torch import nn

RUNTIME_ENV = "SUMO_BRIDGE_RUNTIME"
OPSET = 18
# both decoders: SSDS plans measured 81 -> 32 ms (on a quiet host; an earlier, loaded measurement had seen no gain)
DECODERS = ("dit", "ssds")
_SOURCES = ("model.py", "encoder.py", "dit.py", "ssds.py", "layers.py", "runtime.py")
_failed: set[tuple[str, str]] = set()  # (digest, part) whose export failed here: torch from then on, warned once
_sessions: dict[tuple[str, int], "_Graph"] = {}  # (graph key, torch threads) -> session


def enabled(model: nn.Module) -> bool:
    """Whether `model`'s fast path runs on ONNX Runtime here."""
    if os.environ.get(RUNTIME_ENV, "onnx").strip().lower() == "torch" or model.training:
        return False
    if getattr(getattr(model, "cfg", None), "decoder", None) not in DECODERS:
        return False
    digest = getattr(model, "checkpoint_digest", None)
    if digest is None or (digest, "all") in _failed:
        return False
    try:
        import onnxruntime  # noqa: F401
    except ImportError:
        _fail(digest, "all", "onnxruntime is not installed")
        return False
    return True


def _fail(digest: str, part: str, why: str) -> None:
    if (digest, part) not in _failed:
        _failed.add((digest, part))
        warnings.warn(f"the diffusion model's {part} runs on eager torch (slower): {why}", RuntimeWarning,
                      stacklevel=3)


def cache_dir() -> Path:
    """Where exported graphs are kept: beside the network cache ($SUMO_BRIDGE_CACHE)."""
    from networks.cache import cache_root

    return cache_root() / "onnx"


@functools.cache
def _code_digest() -> str:
    here = Path(__file__).parent
    h = hashlib.sha256()
    for name in _SOURCES:
        h.update((here / name).read_bytes())
    return h.hexdigest()


class _Graph:
    """One exported function of the model as an ONNX Runtime session, called with torch tensors."""

    def __init__(self, data: bytes, names: list[str]):
        import onnxruntime as ort

        so = ort.SessionOptions()
        so.intra_op_num_threads = max(1, torch.get_num_threads())
        so.inter_op_num_threads = 1
        so.add_session_config_entry("session.intra_op.allow_spinning", "0")  # no busy threads between calls
        so.log_severity_level = 3
        self.session = ort.InferenceSession(data, so, providers=["CPUExecutionProvider"])
        self.names = names

    def feed(self, *args: torch.Tensor) -> dict[str, np.ndarray]:
        """The session's inputs for `args`, in the exported order (a prefix of them is fine)."""
        return {n: np.ascontiguousarray(a.detach().numpy()) for n, a in zip(self.names, args)}

    def run(self, feed: dict[str, np.ndarray]) -> list[torch.Tensor]:
        return [torch.from_numpy(o) for o in self.session.run(None, feed)]


def _graph(model: nn.Module, part: str, fn: nn.Module, args: tuple[torch.Tensor, ...]) -> "_Graph | None":
    """The session of `fn(*args)` for these input shapes: from this process, the disk cache, or a new export."""
    digest = model.checkpoint_digest
    if (digest, part) in _failed:
        return None
    shapes = ";".join(f"{tuple(a.shape)}{a.dtype}" for a in args)
    key = hashlib.sha256("|".join([digest, part, shapes, torch.__version__, str(OPSET),
                                   _code_digest()]).encode()).hexdigest()[:24]
    threads = torch.get_num_threads()
    if (key, threads) in _sessions:
        return _sessions[(key, threads)]
    names = [f"in{i}" for i in range(len(args))]
    path = cache_dir() / f"{part}-{key}.onnx"
    try:
        try:
            graph = _Graph(path.read_bytes(), names) if path.is_file() else None
        except Exception:  # noqa: BLE001 - a truncated or foreign cache file: export it again
            graph = None
        if graph is None:
            graph = _Graph(_export(fn, args, names, path), names)
    except Exception as err:  # noqa: BLE001 - the exporter and the runtime raise many types; torch still works
        _fail(digest, part, f"it did not export to ONNX ({type(err).__name__}: {' '.join(str(err).split())[:200]})")
        return None
    _sessions[(key, threads)] = graph
    return graph


def _export(fn: nn.Module, args: tuple[torch.Tensor, ...], names: list[str], path: Path) -> bytes:
    """fn(*args) as ONNX bytes, also written atomically to `path` for the next process.

    `fn` in eval mode: the exporter restores the mode it found, recursively, so a wrapper left in its default
    training mode would put the model it wraps in training mode."""
    fn.eval()
    buf = io.BytesIO()
    fastpath = torch.backends.mha.get_fastpath_enabled()
    torch.backends.mha.set_fastpath_enabled(False)  # the fused encoder-layer op has no ONNX form
    try:
        with warnings.catch_warnings(), torch.no_grad():
            warnings.simplefilter("ignore")
            torch.onnx.export(fn, args, buf, dynamo=False, opset_version=OPSET, input_names=names,
                              do_constant_folding=True, verbose=False)
    finally:
        torch.backends.mha.set_fastpath_enabled(fastpath)
    data = buf.getvalue()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)
    return data


class _Encoder(nn.Module):
    """model.encode(batch) with the batch's tensors as positional inputs (the keys the encoder reads)."""

    def __init__(self, model: nn.Module, keys: list[str]):
        super().__init__()
        self.model, self.keys = model, keys

    def forward(self, *values: torch.Tensor):
        return self.model.encode(dict(zip(self.keys, values)))


class _Denoise(nn.Module):
    def __init__(self, model: nn.Module):
        super().__init__()
        self.model = model

    def forward(self, ctx, ctx_valid, route, current, agent_valid, x_t, t):
        return self.model.denoise((ctx, ctx_valid, route), current, agent_valid, x_t, t)


class _KeyLog(dict):
    """A batch dict that remembers which keys were read, in order."""

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.read: list[str] = []

    def __getitem__(self, key):
        if key not in self.read:
            self.read.append(key)
        return super().__getitem__(key)


_encoder_keys: dict[str, list[str]] = {}


def encode(model: nn.Module, batch: dict[str, torch.Tensor]):
    """model.encode(batch) on ONNX Runtime, or None where it cannot run there."""
    digest = model.checkpoint_digest
    if digest not in _encoder_keys:
        log = _KeyLog(batch)
        with torch.no_grad():
            model.encode(log)
        _encoder_keys[digest] = log.read
    keys = _encoder_keys[digest]
    args = tuple(batch[k] for k in keys)
    graph = _graph(model, "encoder", _Encoder(model, keys), args)
    if graph is None:
        return None
    ctx, valid, route = graph.run(graph.feed(*args))
    return ctx, valid, route


class Denoiser:
    """denoise(x_t, t) -> x0 for one encoded scene, on ONNX Runtime (the context fed once per plan)."""

    def __init__(self, graph: "_Graph", context, current: torch.Tensor, agent_valid: torch.Tensor):
        self.graph = graph
        self.feed = graph.feed(*context, current, agent_valid)
        self.x_name, self.t_name = graph.names[5], graph.names[6]
        self.B = current.shape[0]

    def __call__(self, x_t: torch.Tensor, t: float) -> torch.Tensor:
        self.feed[self.x_name] = np.ascontiguousarray(x_t.detach().numpy())
        self.feed[self.t_name] = np.full((self.B,), float(t), dtype=np.float32)
        return self.graph.run(self.feed)[0]


def denoiser(model: nn.Module, context, current: torch.Tensor, agent_valid: torch.Tensor) -> "Denoiser | None":
    """The ONNX Runtime denoiser of one scene, or None where it cannot run there."""
    B, A = current.shape[:2]
    cfg = model.cfg
    ctx, ctx_valid, route = context
    if ctx.shape[0] != B:  # one encoded scene for a batch of samples
        ctx, ctx_valid, route = ctx.expand(B, -1, -1), ctx_valid.expand(B, -1), route.expand(B, -1)
    x = torch.zeros(B, A, cfg.future, 4)
    t = torch.full((B,), 0.5)
    args = (ctx, ctx_valid, route, current, agent_valid, x, t)
    graph = _graph(model, "denoiser", _Denoise(model), args)
    return None if graph is None else Denoiser(graph, (ctx, ctx_valid, route), current, agent_valid)
