"""``monoshot models install [--pose]`` / ``monoshot models list``: the engine's model files.

``install`` checks that the shipped ReleaseRelationNet (``worker/models/release_net.onnx``, trained by
the project's own script on its own synthetic data: see worker/models/README.md) loads on onnxruntime
and prints its size and validation figures.

``install --pose`` builds the offline pose backend (``worker/pipeline/pose_blazepose.py``): it fetches
the ``mediapipe`` wheel with the ordinary package client (``pip download mediapipe==0.10.14 --no-deps``;
the registry is used here, at install time only, never at run time), extracts BlazePose's
``pose_landmark_full.tflite`` (Apache-2.0) and the TFLite flatbuffer schema that ships beside it, and
converts the model to ONNX with the small converter below (the model uses nine TFLite ops only), so
that the engine runs it on onnxruntime like every other model. Nothing is installed into the
environment: no second OpenCV, no numpy change. ``--wheel FILE`` uses a wheel already on disk.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import logging
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

log = logging.getLogger(__name__)

MEDIAPIPE_SPEC = "mediapipe==0.10.14"   # the last 0.10.x wheels that still carry the .tflite files
TFLITE_MEMBER = "mediapipe/modules/pose_landmark/pose_landmark_full.tflite"
SCHEMA_MEMBER = "mediapipe/tasks/metadata/schema_py_generated.py"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("action", choices=("install", "list"), help="install: check/fetch; list: show")
    parser.add_argument("--pose", action="store_true", help="also install the offline pose model (BlazePose)")
    parser.add_argument("--wheel", default=None, help="a mediapipe 0.10.x wheel already downloaded")
    parser.add_argument("--models-dir", default=None, help="where to write the pose model "
                        "(default: worker/models)")


def _describe(path: Path) -> str:
    from worker.pipeline.release.net import ReleaseNet

    if not path.is_file():
        return f"{path}: missing"
    ReleaseNet(path)  # raises ModelError (exit 2) when the file is not a usable model
    line = f"{path}: ok, {path.stat().st_size / 1e6:.2f} MB"
    meta = path.with_name(path.name + ".json")
    if meta.is_file():
        val = (json.loads(meta.read_text(encoding="utf-8")).get("validation") or {}).get("all") or {}
        if val:
            line += (f", validation mean |error| {val.get('mean_abs_frames')} frames, "
                     f"within 1 frame {val.get('within_1')}")
    return line


# ------------------------------------------------------------------------------------------------
# TFLite -> ONNX for BlazePose's landmark model

def _load_schema(path: Path) -> Any:
    spec = importlib.util.spec_from_file_location("_tflite_schema", path)
    if spec is None or spec.loader is None:
        raise RuntimeError(f"cannot load the TFLite schema from {path}")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _same_pads(size: int, k: int, stride: int, dilation: int = 1) -> tuple[int, int]:
    """TensorFlow 'SAME' padding (begin, end) of one axis."""
    k_eff = (k - 1) * dilation + 1
    out = -(-size // stride)
    total = max((out - 1) * stride + k_eff - size, 0)
    return total // 2, total - total // 2


def convert_tflite_to_onnx(tflite_path: Path, schema_path: Path, onnx_path: Path,
                           outputs: tuple[str, ...] = ("Identity", "Identity_1")) -> Path:
    """Convert a float (fp16-weight) TFLite CNN to ONNX: NHWC graph in, NCHW graph out.

    Supported ops: DEQUANTIZE (of constants), CONV_2D, DEPTHWISE_CONV_2D, ADD, PAD, RESIZE_BILINEAR,
    RESHAPE, MAX_POOL_2D, LOGISTIC, with fused RELU / RELU6. The ONNX input is NCHW float32
    ``input`` [1, 3, H, W]; ``outputs`` keep their TFLite names and layouts (flat tensors).

    Raises:
        RuntimeError: an operator outside the supported set.
    """
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    tfl = _load_schema(schema_path)
    buf = tflite_path.read_bytes()
    model = tfl.Model.GetRootAs(buf, 0)
    g = model.Subgraphs(0)
    op_names = {v: k for k, v in vars(tfl.BuiltinOperator).items() if not k.startswith("_")}
    np_types = {tfl.TensorType.FLOAT32: np.float32, tfl.TensorType.FLOAT16: np.float16,
                tfl.TensorType.INT32: np.int32, tfl.TensorType.INT64: np.int64}

    def tname(i: int) -> str:
        return f"t{i}"

    def tensor(i: int) -> Any:
        return g.Tensors(i)

    def shape(i: int) -> list[int]:
        return [int(x) for x in tensor(i).ShapeAsNumpy()]

    def const(i: int) -> np.ndarray | None:
        t = tensor(i)
        data = model.Buffers(t.Buffer()).DataAsNumpy()
        if isinstance(data, int) or data is None or len(data) == 0:
            return consts.get(i)
        return np.frombuffer(data.tobytes(), dtype=np_types[t.Type()]).reshape(shape(i))

    nodes: list[Any] = []
    inits: list[Any] = []
    consts: dict[int, np.ndarray] = {}
    nchw: set[int] = set()   # activations held as NCHW in the ONNX graph

    def add_init(name: str, arr: np.ndarray) -> str:
        inits.append(numpy_helper.from_array(np.ascontiguousarray(arr), name))
        return name

    pending: list[Any] = []   # a fused activation's node, appended right after its op's node

    def act(out: str, fused: int) -> str:
        if fused == tfl.ActivationFunctionType.NONE:
            return out
        if fused == tfl.ActivationFunctionType.RELU:
            pending.append(helper.make_node("Relu", [out + "_pre"], [out]))
        elif fused == tfl.ActivationFunctionType.RELU6:
            pending.append(helper.make_node("Clip", [out + "_pre", add_init(out + "_lo", np.array(0, np.float32)),
                                                     add_init(out + "_hi", np.array(6, np.float32))], [out]))
        else:
            raise RuntimeError(f"fused activation {fused} not supported")
        return out + "_pre"

    in_idx = g.Inputs(0)
    in_shape = shape(in_idx)
    nchw.add(in_idx)
    graph_in = helper.make_tensor_value_info("input", TensorProto.FLOAT, [1, in_shape[3], in_shape[1], in_shape[2]])
    nodes.append(helper.make_node("Identity", ["input"], [tname(in_idx)]))

    for k in range(g.OperatorsLength()):
        op = g.Operators(k)
        code = model.OperatorCodes(op.OpcodeIndex())
        name = op_names.get(max(code.BuiltinCode(), code.DeprecatedBuiltinCode()), "?")
        ins = [int(x) for x in op.InputsAsNumpy()]
        outs = [int(x) for x in op.OutputsAsNumpy()]
        o = outs[0]
        opts_tab = op.BuiltinOptions()

        def options(cls: Any, opts_tab: Any = opts_tab) -> Any:
            x = cls()
            x.Init(opts_tab.Bytes, opts_tab.Pos)
            return x

        if name == "DEQUANTIZE":
            deq = const(ins[0])
            if deq is None:
                raise RuntimeError("DEQUANTIZE of a non-constant tensor")
            consts[o] = deq.astype(np.float32)
            continue
        if name in ("CONV_2D", "DEPTHWISE_CONV_2D"):
            w = const(ins[1])
            b = const(ins[2]) if len(ins) > 2 and ins[2] >= 0 else None
            assert w is not None
            x_shape = shape(ins[0])
            if name == "CONV_2D":
                opt = options(tfl.Conv2DOptions)
                wt = w.transpose(0, 3, 1, 2)       # OHWI -> OIHW
                group = 1
            else:
                opt = options(tfl.DepthwiseConv2DOptions)
                if opt.DepthMultiplier() not in (0, 1):
                    raise RuntimeError("depth multiplier > 1 not supported")
                wt = w.transpose(3, 0, 1, 2)       # 1HWO -> O1HW
                group = x_shape[3]
            kh, kw = wt.shape[2], wt.shape[3]
            sh, sw = opt.StrideH(), opt.StrideW()
            dh, dw = opt.DilationHFactor() or 1, opt.DilationWFactor() or 1
            if opt.Padding() == tfl.Padding.SAME:
                ph, pw = _same_pads(x_shape[1], kh, sh, dh), _same_pads(x_shape[2], kw, sw, dw)
            else:
                ph, pw = (0, 0), (0, 0)
            inputs = [tname(ins[0]), add_init(f"w{k}", wt.astype(np.float32))]
            if b is not None:
                inputs.append(add_init(f"b{k}", b.astype(np.float32)))
            pre = act(tname(o), opt.FusedActivationFunction())
            nodes.append(helper.make_node("Conv", inputs, [pre], kernel_shape=[kh, kw], strides=[sh, sw],
                                          dilations=[dh, dw], pads=[ph[0], pw[0], ph[1], pw[1]], group=group))
            nchw.add(o)
        elif name == "ADD":
            opt = options(tfl.AddOptions)
            names = []
            for i in ins:
                cval = const(i)
                if cval is not None:
                    cval = cval.astype(np.float32)
                    if cval.ndim == 4:
                        cval = cval.transpose(0, 3, 1, 2)
                    elif cval.ndim == 1 and len(shape(o)) == 4:
                        cval = cval.reshape(1, -1, 1, 1)
                    names.append(add_init(f"c{k}_{i}", cval))
                else:
                    names.append(tname(i))
            pre = act(tname(o), opt.FusedActivationFunction())
            nodes.append(helper.make_node("Add", names, [pre]))
            if any(i in nchw for i in ins):
                nchw.add(o)
        elif name == "PAD":
            pconst = const(ins[1])
            assert pconst is not None
            p = np.asarray(pconst, dtype=np.int64).reshape(-1, 2)
            if ins[0] in nchw:
                p = p[[0, 3, 1, 2]]
                nchw.add(o)
            pads = np.concatenate([p[:, 0], p[:, 1]]).astype(np.int64)
            nodes.append(helper.make_node("Pad", [tname(ins[0]), add_init(f"p{k}", pads)], [tname(o)], mode="constant"))
        elif name == "RESIZE_BILINEAR":
            opt = options(tfl.ResizeBilinearOptions)
            size = np.asarray(const(ins[1]), dtype=np.int64).reshape(-1)
            x_shape = shape(ins[0])
            sizes = np.array([x_shape[0], x_shape[3], size[0], size[1]], dtype=np.int64)
            mode = "align_corners" if opt.AlignCorners() else ("half_pixel" if opt.HalfPixelCenters() else "asymmetric")
            nodes.append(helper.make_node("Resize", [tname(ins[0]), "", "", add_init(f"s{k}", sizes)], [tname(o)],
                                          mode="linear", coordinate_transformation_mode=mode))
            nchw.add(o)
        elif name == "MAX_POOL_2D":
            opt = options(tfl.Pool2DOptions)
            x_shape = shape(ins[0])
            kh, kw, sh, sw = opt.FilterHeight(), opt.FilterWidth(), opt.StrideH(), opt.StrideW()
            if opt.Padding() == tfl.Padding.SAME:
                ph, pw = _same_pads(x_shape[1], kh, sh), _same_pads(x_shape[2], kw, sw)
            else:
                ph, pw = (0, 0), (0, 0)
            pre = act(tname(o), opt.FusedActivationFunction())
            nodes.append(helper.make_node("MaxPool", [tname(ins[0])], [pre], kernel_shape=[kh, kw], strides=[sh, sw],
                                          pads=[ph[0], pw[0], ph[1], pw[1]]))
            nchw.add(o)
        elif name == "RESHAPE":
            src = tname(ins[0])
            if ins[0] in nchw:   # back to TFLite's NHWC element order before flattening
                nodes.append(helper.make_node("Transpose", [src], [src + "_nhwc"], perm=[0, 2, 3, 1]))
                src = src + "_nhwc"
            new_shape = np.asarray(shape(o), dtype=np.int64)
            nodes.append(helper.make_node("Reshape", [src, add_init(f"r{k}", new_shape)], [tname(o)]))
        elif name == "LOGISTIC":
            nodes.append(helper.make_node("Sigmoid", [tname(ins[0])], [tname(o)]))
            if ins[0] in nchw:
                nchw.add(o)
        else:
            raise RuntimeError(f"TFLite op {name} is not supported by this converter")
        nodes.extend(pending)
        pending.clear()

    out_infos = []
    by_name = {tensor(g.Outputs(i)).Name().decode(): int(g.Outputs(i)) for i in range(g.OutputsLength())}
    for out_name in outputs:
        i = by_name[out_name]
        src = tname(i)
        shp = shape(i)
        if i in nchw:
            nodes.append(helper.make_node("Transpose", [src], [out_name], perm=[0, 2, 3, 1]))
        else:
            nodes.append(helper.make_node("Identity", [src], [out_name]))
        out_infos.append(helper.make_tensor_value_info(out_name, TensorProto.FLOAT, shp))
    graph = helper.make_graph(nodes, "blazepose_landmark_full", [graph_in], out_infos, initializer=inits)
    onnx_model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)],
                                   producer_name="monoshot models install --pose")
    onnx_model.ir_version = 8
    onnx.checker.check_model(onnx_model)
    onnx_path.parent.mkdir(parents=True, exist_ok=True)
    onnx.save(onnx_model, str(onnx_path))
    return onnx_path


def install_pose(models_dir: Path, wheel: Path | None = None) -> Path:
    """Fetch (pip download), extract and convert BlazePose's landmark model; returns the ONNX path."""
    with tempfile.TemporaryDirectory() as tmp:
        tmpd = Path(tmp)
        if wheel is None:
            cmd = [sys.executable, "-m", "pip", "download", MEDIAPIPE_SPEC, "--no-deps", "-d", str(tmpd)]
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
            if proc.returncode != 0:
                raise RuntimeError(f"pip download {MEDIAPIPE_SPEC} failed: {proc.stderr.strip()[-400:]}")
            wheels = sorted(tmpd.glob("mediapipe-*.whl"))
            if not wheels:
                raise RuntimeError("pip download gave no mediapipe wheel")
            wheel = wheels[0]
        with zipfile.ZipFile(wheel) as z:
            names = set(z.namelist())
            if TFLITE_MEMBER not in names or SCHEMA_MEMBER not in names:
                raise RuntimeError(f"{wheel.name} does not carry {TFLITE_MEMBER}; use {MEDIAPIPE_SPEC}")
            tfl = tmpd / "pose_landmark_full.tflite"
            sch = tmpd / "schema_py_generated.py"
            tfl.write_bytes(z.read(TFLITE_MEMBER))
            sch.write_bytes(z.read(SCHEMA_MEMBER))
        out = models_dir / "pose_landmark_full.onnx"
        convert_tflite_to_onnx(tfl, sch, out)
        (models_dir / "pose_landmark_full.source.json").write_text(json.dumps(
            {"from": wheel.name, "member": TFLITE_MEMBER, "licence": "Apache-2.0 (MediaPipe)",
             "converter": "worker/commands/models.py convert_tflite_to_onnx"}, indent=1) + "\n", encoding="utf-8")
    return out


def run(args: argparse.Namespace) -> int:
    from worker.commands import UsageError
    from worker.pipeline.release.net import DEFAULT_MODEL

    print(_describe(DEFAULT_MODEL))
    models_dir = Path(args.models_dir) if args.models_dir else DEFAULT_MODEL.parent
    pose_path = models_dir / "pose_landmark_full.onnx"
    if args.action == "list":
        print(f"{pose_path}: {'present' if pose_path.is_file() else 'not installed (monoshot models install --pose)'}")
        return 0
    if args.pose:
        try:
            import onnx  # noqa: F401
        except ModuleNotFoundError as exc:
            raise UsageError("converting the pose model needs the 'onnx' package (pip install onnx)") from exc
        try:
            out = install_pose(models_dir, Path(args.wheel) if args.wheel else None)
        except (RuntimeError, subprocess.TimeoutExpired, zipfile.BadZipFile) as exc:
            raise UsageError(f"pose model not installed: {exc}") from exc
        print(f"{out}: ok, {out.stat().st_size / 1e6:.2f} MB (BlazePose landmark, full)")
    return 0
