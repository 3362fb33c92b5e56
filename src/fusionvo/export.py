"""Export a checkpoint's two nets as graphs another runtime runs: ``depth.onnx`` and ``pose.onnx``.

``python -m fusionvo.export ckpt=PATH [format=onnx|pt2] [out=DIR]`` (conf/export.yaml).

Both graphs have a dynamic batch axis 0; the image size is the checkpoint's ``image_size`` ``(H, W)``:

========== ================================================ ====================================================
graph      inputs (float32)                                 outputs (float32)
========== ================================================ ====================================================
depth      ``image`` ``(B, 3, H, W)``, RGB in [0, 1]        ``disp_0`` … ``disp_3`` ``(B, 1, H/2^s, W/2^s)``: the
                                                            sigmoid disparity of scale ``s`` (``disp_0`` at full
                                                            resolution: what odometry feeds the pose net)
pose       ``rgb_target``, ``rgb_source`` ``(B, 3, H, W)``  ``pose`` ``(B, 6)``: ``T_target→source`` as
           and/or ``disp_target``, ``disp_source``         ``[tx, ty, tz, rx, ry, rz]``, rotation as the
           ``(B, 1, H, W)`` (each frame's ``disp_0``)       metadata's ``rotation`` says, output scale applied
========== ================================================ ====================================================

A pose net takes the RGB inputs when its class ``uses_rgb`` and the disparity inputs when it ``uses_depth``
(``rgb``: the RGB pair only, ``depth``: the disparity pair only, the fusions and plug-ins that use both:
all four). The pose graph computes ``pose_net(rgb_target, rgb_source, disp_target, disp_source)`` of an
inference copy (:func:`fusionvo.models.freeze`: batch norms folded, mlf's channel-exchange decisions fixed
as the checkpoint's ``|γ|`` have them, so the exchange is part of the graph). For odometry feed the earlier
frame as target: ``M_t = T_t→t+1^-1`` (docs/architecture.md). Depth from disparity:
``fusionvo.geometry.disp_to_depth(disp, min_depth, max_depth)`` with the metadata's range.

Each file records what a consumer needs (ONNX ``metadata_props``; a pt2 archive's ``extra/fusionvo.json``;
:func:`read_metadata` reads either): ``net``, ``fusion``, ``input_size`` (``"HxW"``), ``inputs``,
``outputs``, the depth range or the rotation, output scale and exchanged channels, the checkpoint's name.

Formats: ``onnx``, ``torch.export`` with a symbolic batch, then ``torch.onnx.export`` of that program (the
dynamo-based exporter); ``pt2``, the ``torch.export`` program itself (``torch.export.load(path).module()``).
TorchScript is not offered: its tracer fixes the batch size of the pose nets' pair stacking (the slice
copies of ``PoseNet.rgb_pair`` / ``depth_pair``), so a traced pose net runs only at its traced batch.

With ``verify=true`` (the default) each graph is run before it is renamed into place (ONNX Runtime on the
CPU, or the loaded program) at batch 1 and 3 on random inputs against the checkpoint's nets in PyTorch
(fp32, eval): a difference above ``tolerance`` (1e-4) on any output is a failure (exit code 1) that
leaves no file.

    >>> from fusionvo.export import export_checkpoint
    >>> graphs = export_checkpoint("run/checkpoints/best.ckpt", "run/export")  # doctest: +SKIP
    >>> [(g.path.name, g.inputs) for g in graphs]  # doctest: +SKIP
    [('depth.onnx', ('image',)), ('pose.onnx', ('rgb_target', 'rgb_source', 'disp_target', 'disp_source'))]
"""

from __future__ import annotations

import io
import json
import logging
import tempfile
import time
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
import torch.nn as nn

from fusionvo.geometry import DEPTH_RANGE
from fusionvo.models.depth import NUM_SCALES
from fusionvo.models.frozen import StreamConv2d, freeze
from fusionvo.utils.atomic import atomic_path

FORMATS: tuple[str, ...] = ("onnx", "pt2")
SUFFIXES = {"onnx": ".onnx", "pt2": ".pt2"}
DEPTH_INPUT = "image"
DEPTH_OUTPUTS: tuple[str, ...] = tuple(f"disp_{s}" for s in range(NUM_SCALES))
RGB_INPUTS: tuple[str, ...] = ("rgb_target", "rgb_source")
DISP_INPUTS: tuple[str, ...] = ("disp_target", "disp_source")
POSE_OUTPUT = "pose"
TOLERANCE = 1e-4
CHECK_BATCHES: tuple[int, ...] = (1, 3)
METADATA_FILE = "fusionvo.json"  # a pt2 archive's extra file with the metadata
EXPORT_EXTRA = "pip install 'fusionvo[export]' (onnx, onnxscript, onnxruntime)"

# the exporters' progress and optimiser notes (hundreds of lines per graph): errors only
_EXPORTER_LOGGERS = ("torch.onnx", "torch.export", "torch._export", "onnxscript", "onnx_ir")


class ExportMismatch(RuntimeError):
    """An exported graph's outputs differ from the PyTorch nets' by more than the tolerance."""


class MissingExportPackage(RuntimeError):
    """A package the format needs (onnx, onnxscript, onnxruntime) is not installed."""


# ------------------------------------------------------------------------------------ the graphs


class _SplitStreamConv2d(nn.Module):
    """:class:`~fusionvo.models.frozen.StreamConv2d` with its streams split by ``unflatten``.

    ``chunk`` on the stacked batch makes ``torch.export`` fix the batch size (its chunk count is a floor
    division the shape solver cannot prove constant); ``(S·B, C, H, W) → (S, B, C, H, W)`` keeps it symbolic.
    """

    def __init__(self, conv: StreamConv2d) -> None:
        super().__init__()
        self.streams = conv.streams

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        parts = x.unflatten(0, (len(self.streams), -1))
        return torch.cat([conv(parts[k]) for k, conv in enumerate(self.streams)])


def _split_streams(module: nn.Module) -> nn.Module:
    """``module`` with every stream conv in it replaced by :class:`_SplitStreamConv2d` (in place)."""
    for name, child in module.named_children():
        if isinstance(child, StreamConv2d):
            setattr(module, name, _SplitStreamConv2d(child))
        else:
            _split_streams(child)
    return module


def inference_copy(net: nn.Module) -> nn.Module:
    """The copy of ``net`` that is exported: :func:`~fusionvo.models.freeze` (eval, fp32, batch norms
    folded, exchanges fixed) with the stream convs split as :class:`_SplitStreamConv2d` does."""
    return _split_streams(freeze(net).float())


class DepthGraph(nn.Module):
    """The depth net as a graph: ``image`` ``(B, 3, H, W)`` in [0, 1] → the tuple of the four sigmoid
    disparities ``(B, 1, H/2^s, W/2^s)``, ``s = 0..3`` (``DepthOutput.disp``)."""

    def __init__(self, depth_net: nn.Module) -> None:
        super().__init__()
        self.net = inference_copy(depth_net)

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, ...]:
        return tuple(self.net(image).disp)


class PoseGraph(nn.Module):
    """A pose net as a graph: the inputs of :func:`pose_input_names` by keyword → ``(B, 6)`` pose.

    The call is the net's own, with ``source_is_previous=False`` (no pair is swapped, so a
    ``temporal_order`` net's swap branch is left out). An ``antisymmetric`` net's two orders are stacked
    here, ``(f(a, b) − f(b, a)) / 2`` as ``PoseNet.forward`` computes it, but halved with ``unflatten``
    instead of ``chunk`` (see :class:`_SplitStreamConv2d`).
    """

    def __init__(self, pose_net: nn.Module) -> None:
        super().__init__()
        net = inference_copy(pose_net)
        self.antisymmetric = bool(getattr(net, "antisymmetric", False))
        net.antisymmetric = False
        net.temporal_order = False  # with source_is_previous=False its forward swaps nothing
        self.net = net

    def forward(
        self,
        rgb_target: torch.Tensor | None = None,
        rgb_source: torch.Tensor | None = None,
        disp_target: torch.Tensor | None = None,
        disp_source: torch.Tensor | None = None,
    ) -> torch.Tensor:
        given = [x for x in (rgb_target, rgb_source, disp_target, disp_source) if x is not None]
        for x in given[1:]:  # one batch symbol from here on: sizes derived from several do not simplify
            torch._check(x.shape[0] == given[0].shape[0])
        if not self.antisymmetric:
            return self.net(rgb_target, rgb_source, disp_target, disp_source)
        rgb_target, rgb_source = _both_orders(rgb_target, rgb_source)
        disp_target, disp_source = _both_orders(disp_target, disp_source)
        pose = self.net(rgb_target, rgb_source, disp_target, disp_source).unflatten(0, (2, -1))
        return (pose[0] - pose[1]) / 2


def _both_orders(first: torch.Tensor | None, second: torch.Tensor | None):
    if first is None or second is None:
        return first, second
    return torch.cat([first, second]), torch.cat([second, first])


def pose_input_names(pose_net: nn.Module) -> tuple[str, ...]:
    """The pose graph's inputs: ``rgb_target, rgb_source`` if the net ``uses_rgb``, then
    ``disp_target, disp_source`` if it ``uses_depth``."""
    names = RGB_INPUTS if getattr(pose_net, "uses_rgb", True) else ()
    return names + (DISP_INPUTS if getattr(pose_net, "uses_depth", True) else ())


def example_inputs(names: Sequence[str], batch: int, size: Sequence[int], seed: int = 0) -> dict[str, torch.Tensor]:
    """Random float32 inputs by name: ``(batch, 3, H, W)`` for ``image``/``rgb_*`` (in [0, 1]),
    ``(batch, 1, H, W)`` for ``disp_*`` (in (0.01, 0.99), where a sigmoid disparity lies)."""
    generator = torch.Generator().manual_seed(seed)
    height, width = (int(s) for s in size)
    out = {}
    for name in names:
        if name.startswith("disp"):
            out[name] = 0.01 + 0.98 * torch.rand(batch, 1, height, width, generator=generator)
        else:
            out[name] = torch.rand(batch, 3, height, width, generator=generator)
    return out


# ------------------------------------------------------------------------------------ the metadata


def exchanged_channels(pose_net: nn.Module) -> int | None:
    """Channels the net's channel exchange swaps at its current ``|γ|`` (None: a net without exchange)."""
    counts = pose_net.exchange_counts() if hasattr(pose_net, "exchange_counts") else []
    return sum(c.exchanged for c in counts) if counts else None


def graph_metadata(kind: str, pose_net: nn.Module, meta: Mapping[str, Any], inputs: Sequence[str],
                   outputs: Sequence[str], source: str | None = None) -> dict[str, str]:
    """What a graph file records (all strings): ``net`` (depth | pose), ``fusion``, ``input_size``
    (``"HxW"``), its ``inputs``/``outputs``, the depth range (depth) or the rotation and output scale
    (pose), the exchanged channels of a net with channel exchange, the checkpoint's file name."""
    from fusionvo import __version__

    height, width = (int(s) for s in meta["image_size"])
    data = {
        "producer": f"fusionvo {__version__}",
        "net": kind,
        "fusion": str(getattr(type(pose_net), "name", "") or meta["pose_net"]["name"]),
        "input_size": f"{height}x{width}",
        "batch_axis": "0 (dynamic)",
        "inputs": ",".join(inputs),
        "outputs": ",".join(outputs),
        "depth_source": str(meta.get("depth_source", "predicted")),
    }
    if kind == "depth":
        data.update(min_depth=repr(float(meta.get("min_depth", DEPTH_RANGE[0]))),
                    max_depth=repr(float(meta.get("max_depth", DEPTH_RANGE[1]))),
                    disparity="sigmoid; depth = 1 / (1/max_depth + (1/min_depth - 1/max_depth) * disp)")
    else:
        data.update(rotation=str(getattr(pose_net, "rotation", "axisangle")),
                    output_scale=repr(float(getattr(pose_net, "output_scale", 1.0))),
                    pose="T_target->source as [tx, ty, tz, rx, ry, rz], output scale applied",
                    temporal_order=str(bool(getattr(pose_net, "temporal_order", False))).lower())
        exchanged = exchanged_channels(pose_net)
        if exchanged is not None:
            data["exchanged_channels"] = str(exchanged)
    if source is not None:
        data["checkpoint"] = source
    return data


def _load_pt2(path: Path, extra_files: dict[str, Any] | None = None) -> torch.export.ExportedProgram:
    """``torch.export.load`` of the archive at ``path``, read as bytes: the loader wants a ``.pt2`` name,
    and an export checks its file under the temporary name of :func:`~fusionvo.utils.atomic.atomic_path`."""
    return torch.export.load(io.BytesIO(Path(path).read_bytes()), extra_files=extra_files)


def read_metadata(path: str | Path) -> dict[str, str]:
    """The metadata of an exported graph file (``.onnx``: its ``metadata_props``; ``.pt2``: its
    ``fusionvo.json``)."""
    path = Path(path)
    if path.suffix == ".pt2":
        extra = {METADATA_FILE: ""}
        _load_pt2(path, extra)
        return json.loads(extra[METADATA_FILE])
    import onnx

    model = onnx.load(str(path), load_external_data=False)
    return {prop.key: prop.value for prop in model.metadata_props}


# ------------------------------------------------------------------------------------ exporting


@dataclass
class ExportedGraph:
    """One written graph: ``kind`` (depth | pose), ``path``, its ``inputs``/``outputs`` names, the
    export's ``seconds`` and, when verified, ``max_abs_diff`` ``{batch: max |exported − PyTorch|}``
    over every output."""

    kind: str
    path: Path
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    seconds: float
    max_abs_diff: dict[int, float] = field(default_factory=dict)


def _require(*modules: str) -> None:
    import importlib

    for name in modules:
        try:
            importlib.import_module(name)
        except ImportError as err:
            raise MissingExportPackage(f"format=onnx needs {name}, which is not installed ({err}): "
                                       f"{EXPORT_EXTRA}") from None


@contextmanager
def _quiet_exporters() -> Iterator[None]:
    """The exporters' loggers at ERROR and their FutureWarnings off inside the block."""
    loggers = [logging.getLogger(name) for name in _EXPORTER_LOGGERS]
    levels = [logger.level for logger in loggers]
    for logger in loggers:
        logger.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)
            yield
    finally:
        for logger, level in zip(loggers, levels):
            logger.setLevel(level)


def export_program(graph: nn.Module, inputs: Mapping[str, torch.Tensor]) -> torch.export.ExportedProgram:
    """``torch.export`` of ``graph`` called with keyword ``inputs``, their axis 0 one symbolic batch.

    Raises:
        RuntimeError: the graph fixes the batch size somewhere (torch.export's constraint violation).
    """
    batch = torch.export.Dim("batch", min=1)
    with torch.no_grad():
        return torch.export.export(graph.eval(), (), dict(inputs), dynamic_shapes={k: {0: batch} for k in inputs},
                                   strict=False)


def _onnx_program(program: torch.export.ExportedProgram, name: str, inputs: Sequence[str], outputs: Sequence[str],
                  metadata: Mapping[str, str], opset: int | None) -> Any:
    """``torch.onnx.export`` of ``program`` with the ``metadata`` as its ``metadata_props``; every input and
    output must keep a symbolic axis 0."""
    import onnx_ir

    onnx_program = torch.onnx.export(program, dynamo=True, input_names=list(inputs), output_names=list(outputs),
                                     opset_version=opset, external_data=False, verbose=False)
    model = onnx_program.model
    for value in [*model.graph.inputs, *model.graph.outputs]:
        if value.shape is None or not isinstance(value.shape[0], onnx_ir.SymbolicDim):
            raise RuntimeError(f"{name}: {value.name} has a fixed batch axis {value.shape} in the ONNX graph")
    model.metadata_props.update(metadata)
    model.doc_string = f"fusionvo {metadata['net']} net ({metadata['fusion']}), {metadata['input_size']}"
    return onnx_program


def graph_runner(path: str | Path, fmt: str | None = None, threads: int | None = None
                 ) -> Callable[[Mapping[str, torch.Tensor]], list[torch.Tensor]]:  # fmt: skip
    """A function running the graph file at ``path``: inputs by name → the outputs in order.

    ``fmt`` (default: from the suffix): ``onnx``, ONNX Runtime on the CPU with ``threads`` intra-op threads
    (None: its default); ``pt2``, the program ``torch.export.load`` gives.
    """
    path = Path(path)
    if (fmt or path.suffix.lstrip(".")) == "pt2":
        module = _load_pt2(path).module()

        def run_program(inputs: Mapping[str, torch.Tensor]) -> list[torch.Tensor]:
            with torch.no_grad():
                out = module(**inputs)
            return list(out) if isinstance(out, tuple | list) else [out]

        return run_program
    _require("onnxruntime")
    import onnxruntime

    options = onnxruntime.SessionOptions()
    if threads:
        options.intra_op_num_threads = int(threads)
    options.log_severity_level = 3
    runtime = onnxruntime.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])

    def run_onnx(inputs: Mapping[str, torch.Tensor]) -> list[torch.Tensor]:
        feed = {name: tensor.detach().cpu().numpy() for name, tensor in inputs.items()}
        return [torch.from_numpy(value) for value in runtime.run(None, feed)]

    return run_onnx


def check_graph(path: str | Path, reference: Callable[..., Sequence[torch.Tensor]], inputs: Sequence[str],
                size: Sequence[int], tolerance: float = TOLERANCE, batches: Sequence[int] = CHECK_BATCHES,
                fmt: str | None = None, threads: int | None = None) -> dict[int, float]:
    """Run the graph at ``path`` and ``reference(**inputs)`` (the PyTorch net) at each batch of ``batches``;
    return ``{batch: max |graph − reference|}`` over all outputs.

    Raises:
        ExportMismatch: an output differs by more than ``tolerance`` (or has another shape).
    """
    run = graph_runner(path, fmt, threads)
    diffs = {}
    for batch in batches:
        feed = example_inputs(inputs, batch, size, seed=batch)
        with torch.no_grad():
            expected = [t.float() for t in reference(**feed)]
        got = run(feed)
        if len(got) != len(expected) or any(g.shape != e.shape for g, e in zip(got, expected)):
            raise ExportMismatch(f"{path}: at batch {batch} the graph gives shapes {[tuple(g.shape) for g in got]}, "
                                 f"PyTorch {[tuple(e.shape) for e in expected]}")
        diffs[batch] = max(float((g - e).abs().max()) for g, e in zip(got, expected))
        if not diffs[batch] <= tolerance:
            raise ExportMismatch(f"{path}: at batch {batch} its outputs differ from PyTorch's by up to "
                                 f"{diffs[batch]:.3g} (tolerance {tolerance:g})")
    return diffs


def _depth_reference(depth_net: nn.Module) -> Callable[..., list[torch.Tensor]]:
    return lambda image: list(depth_net(image).disp)


def _pose_reference(pose_net: nn.Module) -> Callable[..., list[torch.Tensor]]:
    def run(rgb_target=None, rgb_source=None, disp_target=None, disp_source=None) -> list[torch.Tensor]:
        return [pose_net(rgb_target, rgb_source, disp_target, disp_source)]

    return run


def export_graph(kind: str, depth_net: nn.Module, pose_net: nn.Module, meta: Mapping[str, Any], path: str | Path,
                 fmt: str = "onnx", batch: int = 2, verify: bool = True, tolerance: float = TOLERANCE,
                 opset: int | None = None, source: str | None = None, threads: int | None = None) -> ExportedGraph:
    """Export the ``kind`` (depth | pose) net to ``path`` in format ``fmt`` (see the module doc).

    Args:
        depth_net, pose_net: the checkpoint's nets (fp32; both are needed for the metadata).
        meta: the checkpoint meta (``image_size``, ``min_depth``, ``max_depth``, ``pose_net``).
        batch: batch size of the example inputs the program is traced with (the axis stays dynamic).
        verify: run the written graph at batch 1 and 3 against the PyTorch net (:func:`check_graph`).
        opset: ONNX opset (None: the exporter's default).
        source: the checkpoint's name, recorded in the metadata.
    """
    if kind not in ("depth", "pose"):
        raise ValueError(f"kind={kind!r}: expected depth or pose")
    if fmt not in FORMATS:
        raise ValueError(f"format={fmt!r}: expected one of {', '.join(FORMATS)}")
    if fmt == "onnx":
        _require("onnx", "onnxscript")
    size = tuple(int(s) for s in meta["image_size"])
    if kind == "depth":
        graph, inputs, outputs, reference = (DepthGraph(depth_net), (DEPTH_INPUT,), DEPTH_OUTPUTS,
                                             _depth_reference(depth_net.eval()))
    else:
        graph, inputs, outputs = PoseGraph(pose_net), pose_input_names(pose_net), (POSE_OUTPUT,)
        reference = _pose_reference(pose_net.eval())
    path = Path(path)
    metadata = graph_metadata(kind, pose_net, meta, inputs, outputs, source)
    tic = time.perf_counter()
    diffs: dict[int, float] = {}
    with atomic_path(path) as tmp:  # verified before it is renamed into place: a failure leaves no file
        with _quiet_exporters():
            program = export_program(graph, example_inputs(inputs, batch, size))
            if fmt == "onnx":
                _onnx_program(program, path.name, inputs, outputs, metadata, opset).save(tmp, external_data=False)
            else:
                torch.export.save(program, tmp, extra_files={METADATA_FILE: json.dumps(metadata, indent=1)})
        seconds = time.perf_counter() - tic
        if verify:
            try:
                diffs = check_graph(tmp, reference, inputs, size, tolerance, fmt=fmt, threads=threads)
            except ExportMismatch as err:
                raise ExportMismatch(str(err).replace(str(tmp), str(path)) + "; nothing written") from None
    return ExportedGraph(kind, path, tuple(inputs), tuple(outputs), seconds, diffs)


def default_out_dir(ckpt: str | Path) -> Path:
    """``<run_dir>/export/<ckpt stem>`` for ``<run_dir>/checkpoints/X.ckpt``, else ``<ckpt dir>/<stem>_export``."""
    ckpt = Path(ckpt)
    if ckpt.parent.name == "checkpoints":
        return ckpt.parent.parent / "export" / ckpt.stem
    return ckpt.parent / f"{ckpt.stem}_export"


def check_out_dir(out: str | Path) -> Path:
    """Create ``out`` if needed and make sure a file can be written in it.

    Raises:
        ValueError: it cannot be created or written (one line naming it and why).
    """
    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=out):
            pass
    except OSError as err:
        raise ValueError(f"out={out}: cannot write the graphs there ({err.strerror or err})") from None
    return out


def load_nets(ckpt: Path, allow_import: str | Sequence[str] | None = None) -> tuple[nn.Module, nn.Module, dict[str, Any]]:
    """``(depth_net, pose_net, meta)`` of the checkpoint (:func:`fusionvo.checkpoint.load_model_checkpoint`;
    ``allow_import``: the packages a plug-in pose net may be imported from, docs/extending.md)."""
    from fusionvo.checkpoint import load_model_checkpoint

    return load_model_checkpoint(ckpt, allow_import=allow_import)


def export_checkpoint(ckpt: str | Path, out: str | Path | None = None, fmt: str = "onnx", nets: Sequence[str] = ("depth", "pose"),
                      batch: int = 2, verify: bool = True, tolerance: float = TOLERANCE, opset: int | None = None,
                      threads: int | None = None, allow_import: str | Sequence[str] | None = None) -> list[ExportedGraph]:
    """Export the nets of the fusionvo checkpoint ``ckpt`` to ``out`` (default :func:`default_out_dir`):
    ``depth.<ext>`` and ``pose.<ext>`` (:func:`export_graph`; ``nets`` picks which).

    Args:
        fmt: ``onnx`` | ``pt2``.
        batch, verify, tolerance, opset, threads: as for :func:`export_graph`.
        allow_import: packages a plug-in pose net may be imported from (:func:`load_nets`).

    Raises:
        FileNotFoundError, CheckpointError, ValueError: a missing or unreadable checkpoint, an unknown
            format or net, an out folder that cannot be written (bad input: one line).
        ExportMismatch: a verified graph differs from the PyTorch net.
        MissingExportPackage: the format needs a package that is not installed.
    """
    from fusionvo.schema import expect_choice

    expect_choice("format", fmt, FORMATS)
    for name in nets:
        expect_choice("nets", name, ("depth", "pose"))
    if isinstance(batch, bool) or not isinstance(batch, int) or batch < 1:
        raise ValueError(f"batch={batch!r}: expected a positive integer")
    if not tolerance > 0:
        raise ValueError(f"tolerance={tolerance!r}: expected a positive number")
    if fmt == "onnx":
        _require("onnx", "onnxscript", *(("onnxruntime",) if verify else ()))
    ckpt = Path(ckpt)
    depth_net, pose_net, meta = load_nets(ckpt, allow_import)  # before out is made: a bad ckpt leaves nothing
    if "image_size" not in meta:
        raise ValueError(f"{ckpt}: checkpoint meta has no 'image_size' [H, W]")
    out = check_out_dir(default_out_dir(ckpt) if out is None else out)
    return [export_graph(kind, depth_net, pose_net, meta, out / f"{kind}{SUFFIXES[fmt]}", fmt, batch, verify,
                         tolerance, opset, ckpt.name, threads) for kind in nets]


# ------------------------------------------------------------------------------------ the command line


def print_summary(graphs: Sequence[ExportedGraph], fmt: str) -> None:
    """One line per written graph: its file, inputs → outputs, export time and verified difference."""
    runtime = "ONNX Runtime" if fmt == "onnx" else "torch.export.load"
    for graph in graphs:
        check = (", ".join(f"batch {b}: {d:.2g}" for b, d in graph.max_abs_diff.items()) if graph.max_abs_diff
                 else "not verified")
        print(f"wrote {graph.path} ({', '.join(graph.inputs)} -> {', '.join(graph.outputs)}; {graph.seconds:.1f} s; "
              f"max |{runtime} - PyTorch| {check})")


def task(cfg: Any) -> None:
    """The Hydra task function: export and print what was written (:func:`fusionvo.utils.cli.run_job`)."""
    from fusionvo.utils.cli import run_job

    run_job(lambda: _run(cfg), debug=cfg.get("debug", False), prog="fusionvo.export",
            failures=(ExportMismatch, MissingExportPackage))


def _run(cfg: Any) -> None:
    from omegaconf import OmegaConf

    from fusionvo.utils.cli import require

    ckpt = require(cfg, "ckpt", "python -m fusionvo.export ckpt=<run_dir>/checkpoints/best.ckpt [format=onnx] [out=DIR]")
    if cfg.get("num_threads") is not None:
        torch.set_num_threads(int(cfg.num_threads))
    nets = cfg.get("nets", ["depth", "pose"])
    graphs = export_checkpoint(
        ckpt=ckpt, out=cfg.get("out"), fmt=str(cfg.format),
        nets=list(nets) if OmegaConf.is_list(nets) else [str(nets)],
        batch=cfg.get("batch", 2), verify=bool(cfg.get("verify", True)),
        tolerance=float(cfg.get("tolerance", TOLERANCE)), opset=cfg.get("opset"), threads=cfg.get("num_threads"),
        allow_import=cfg.get("allow_import"),
    )
    print_summary(graphs, str(cfg.format))


def main(argv: list[str] | None = None) -> None:
    """``python -m fusionvo.export ARGS`` in this process (``argv``: ARGS, None: ``sys.argv[1:]``); a
    failure ends in ``SystemExit`` with the code of :mod:`fusionvo.utils.cli`."""
    from fusionvo.utils.cli import run_hydra_app

    run_hydra_app(task, "export", argv, prog="fusionvo.export")


if __name__ == "__main__":
    main()
