"""Builds the tiny ONNX models the plugin tests run, and their reference outputs.

Each model is a few standard ONNX operators with a known, hand-checkable behaviour, declared with the
tensor names and layouts of the real models a user plugs in (SAM's encoder/decoder, a mask propagator,
LoFTR- and LightGlue-style matchers). `reference.json` holds inputs and the outputs onnxruntime computes
for them, so the tests check tract against an independent runtime as well as the known behaviour.

    python -m venv env && env/bin/pip install onnx==1.23.2 onnxruntime==1.32.0 numpy
    env/bin/python plugins/tests/models/make_models.py
"""

import json
import pathlib

import numpy as np
import onnx
import onnxruntime as ort
from onnx import TensorProto, helper, numpy_helper

HERE = pathlib.Path(__file__).parent
S = 32  # every model's image inputs are S x S
RADIUS = 8.0  # the segmenter's disc radius in model pixels
POINTS = 4  # the segmenter decoder's (padded) point count
SHIFT = 2  # the propagator moves the previous mask this many model pixels to the right


def const(name, array):
    return helper.make_node("Constant", [], [name], value=numpy_helper.from_array(np.asarray(array), name + "_v"))


def save(graph, name):
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)], producer_name="fmov tests")
    model.ir_version = 8
    onnx.checker.check_model(model)
    onnx.save(model, HERE / name)
    return ort.InferenceSession(str(HERE / name), providers=["CPUExecutionProvider"])


def f32(name, shape):
    return helper.make_tensor_value_info(name, TensorProto.FLOAT, shape)


def i64(name, shape):
    return helper.make_tensor_value_info(name, TensorProto.INT64, shape)


def segmenter_encoder():
    """image [1,3,S,S] -> image_embeddings [1,1,S,S]: the mean of the (normalised) channels."""
    nodes = [helper.make_node("ReduceMean", ["image"], ["image_embeddings"], axes=[1], keepdims=1)]
    graph = helper.make_graph(nodes, "encoder", [f32("image", [1, 3, S, S])], [f32("image_embeddings", [1, 1, S, S])])
    return save(graph, "seg_encoder.onnx")


def segmenter_decoder():
    """SAM-style prompt decoder: the mask is the disc of RADIUS around the first point, signed by its
    label, intersected with the pixels whose embedding is positive (brighter than mid-grey)."""
    xs = np.arange(S, dtype=np.float32).reshape(1, 1, 1, S)
    ys = np.arange(S, dtype=np.float32).reshape(1, 1, S, 1)
    nodes = [
        const("gx", xs),
        const("gy", ys),
        const("starts", np.array([0, 0], dtype=np.int64)),
        const("ends_x", np.array([1, 1], dtype=np.int64)),
        const("ends_y", np.array([1, 2], dtype=np.int64)),
        const("starts_y", np.array([0, 1], dtype=np.int64)),
        const("axes", np.array([1, 2], dtype=np.int64)),
        const("axes_l", np.array([1], dtype=np.int64)),
        const("zero", np.array([0], dtype=np.int64)),
        const("one", np.array([1], dtype=np.int64)),
        const("shape4", np.array([1, 1, 1, 1], dtype=np.int64)),
        const("r2", np.array(RADIUS * RADIUS, dtype=np.float32)),
        const("gain", np.array(10.0, dtype=np.float32)),
        helper.make_node("Slice", ["point_coords", "starts", "ends_x", "axes"], ["px0"]),
        helper.make_node("Slice", ["point_coords", "starts_y", "ends_y", "axes"], ["py0"]),
        helper.make_node("Reshape", ["px0", "shape4"], ["px"]),
        helper.make_node("Reshape", ["py0", "shape4"], ["py"]),
        helper.make_node("Slice", ["point_labels", "zero", "one", "axes_l"], ["l0"]),
        helper.make_node("Reshape", ["l0", "shape4"], ["label"]),
        helper.make_node("Sub", ["gx", "px"], ["dx"]),
        helper.make_node("Sub", ["gy", "py"], ["dy"]),
        helper.make_node("Mul", ["dx", "dx"], ["dx2"]),
        helper.make_node("Mul", ["dy", "dy"], ["dy2"]),
        helper.make_node("Add", ["dx2", "dy2"], ["d2"]),
        helper.make_node("Sub", ["r2", "d2"], ["disc"]),
        helper.make_node("Mul", ["disc", "label"], ["signed_disc"]),
        helper.make_node("Mul", ["image_embeddings", "gain"], ["bright"]),
        helper.make_node("Min", ["signed_disc", "bright"], ["masks"]),
        helper.make_node("ReduceMean", ["image_embeddings"], ["iou_predictions0"], axes=[2, 3], keepdims=0),
        helper.make_node("Identity", ["iou_predictions0"], ["iou_predictions"]),
    ]
    graph = helper.make_graph(
        nodes,
        "decoder",
        [f32("image_embeddings", [1, 1, S, S]), f32("point_coords", [1, POINTS, 2]), f32("point_labels", [1, POINTS])],
        [f32("masks", [1, 1, S, S]), f32("iou_predictions", [1, 1])],
    )
    return save(graph, "seg_decoder.onnx")


def segmenter_decoder_sam():
    """The decoder above with SAM's full interface: also mask_input, has_mask_input and orig_im_size,
    and its masks resized to orig_im_size (a shape that depends on an input's value, as in SAM)."""
    base = onnx.load(HERE / "seg_decoder.onnx").graph
    nodes = [n for n in base.node if "masks" not in n.output]
    nodes += [
        helper.make_node("Min", ["signed_disc", "bright"], ["low_res_masks"]),
        # mask_input and has_mask_input take part (times zero), as they do in an exported SAM decoder.
        helper.make_node("ReduceSum", ["mask_input"], ["mask_sum"], keepdims=0),
        helper.make_node("ReduceSum", ["has_mask_input"], ["has_sum"], keepdims=0),
        helper.make_node("Add", ["mask_sum", "has_sum"], ["prompt_sum"]),
        helper.make_node("Sub", ["prompt_sum", "prompt_sum"], ["prompt_zero"]),
        helper.make_node("Add", ["low_res_masks", "prompt_zero"], ["low_res"]),
        helper.make_node("Cast", ["orig_im_size"], ["size_hw"], to=TensorProto.INT64),
        const("batch_chan", np.array([1, 1], dtype=np.int64)),
        helper.make_node("Concat", ["batch_chan", "size_hw"], ["sizes"], axis=0),
        helper.make_node("Resize", ["low_res", "", "", "sizes"], ["masks"], mode="linear"),
    ]
    graph = helper.make_graph(
        nodes,
        "decoder_sam",
        [
            f32("image_embeddings", [1, 1, S, S]),
            f32("point_coords", [1, "num_points", 2]),
            f32("point_labels", [1, "num_points"]),
            f32("mask_input", [1, 1, S, S]),
            f32("has_mask_input", [1]),
            f32("orig_im_size", [2]),
        ],
        [f32("masks", [1, 1, "height", "width"]), f32("iou_predictions", [1, 1]), f32("low_res_masks", [1, 1, S, S])],
        initializer=[],
    )
    return save(graph, "seg_decoder_sam.onnx")


def propagator():
    """prev_image, prev_mask, image -> mask_logits: the previous mask moved SHIFT pixels right (a
    convolution with a shifted delta), intersected with the pixels of `image` brighter than mid-grey.
    Both terms have slopes of about 0.5 per pixel across an edge, so that the minimum of the two,
    interpolated back to the frame, keeps the edge where it is."""
    kernel = np.zeros((1, 1, 1, 2 * SHIFT + 1), dtype=np.float32)
    kernel[0, 0, 0, 0] = 1.0  # ONNX Conv correlates: out[x] = in[x - SHIFT + 0]
    nodes = [
        const("kernel", kernel),
        const("half", np.array(0.5, dtype=np.float32)),
        const("gain", np.array(0.5, dtype=np.float32)),
        helper.make_node("Conv", ["prev_mask", "kernel"], ["moved"], pads=[0, SHIFT, 0, SHIFT]),
        helper.make_node("Sub", ["moved", "half"], ["moved_logit"]),
        helper.make_node("ReduceMean", ["image"], ["grey"], axes=[1], keepdims=1),
        helper.make_node("ReduceMean", ["prev_image"], ["prev_grey"], axes=[1], keepdims=1),
        # prev_image takes part (times zero) so that the model has all three inputs a propagator has.
        helper.make_node("Sub", ["prev_grey", "prev_grey"], ["nothing"]),
        helper.make_node("Add", ["grey", "nothing"], ["grey2"]),
        helper.make_node("Mul", ["grey2", "gain"], ["bright"]),
        helper.make_node("Min", ["moved_logit", "bright"], ["mask_logits"]),
    ]
    graph = helper.make_graph(
        nodes,
        "propagator",
        [f32("prev_image", [1, 3, S, S]), f32("prev_mask", [1, 1, S, S]), f32("image", [1, 3, S, S])],
        [f32("mask_logits", [1, 1, S, S])],
    )
    return save(graph, "propagator.onnx")


def grid_points():
    g = np.arange(4, S, 4, dtype=np.float32)
    xx, yy = np.meshgrid(g, g)
    return np.stack([xx.ravel(), yy.ravel()], axis=1)  # [N, 2]


def matcher_loftr():
    """LoFTR-style: image0, image1 -> keypoints0 [N,2], keypoints1 [N,2], confidence [N]. keypoints0 is a
    fixed grid; keypoints1 is the grid moved right by 10 x (mean(image1) - mean(image0))."""
    kp = grid_points()
    n = kp.shape[0]
    nodes = [
        const("grid", kp),
        const("gain_x", np.array([10.0, 0.0], dtype=np.float32)),
        const("conf", np.linspace(0.5, 1.0, n, dtype=np.float32)),
        helper.make_node("ReduceMean", ["image0"], ["m0"], axes=[0, 1, 2, 3], keepdims=0),
        helper.make_node("ReduceMean", ["image1"], ["m1"], axes=[0, 1, 2, 3], keepdims=0),
        helper.make_node("Sub", ["m1", "m0"], ["dm"]),
        helper.make_node("Mul", ["gain_x", "dm"], ["shift"]),
        helper.make_node("Identity", ["grid"], ["keypoints0"]),
        helper.make_node("Add", ["grid", "shift"], ["keypoints1"]),
        helper.make_node("Identity", ["conf"], ["confidence"]),
    ]
    graph = helper.make_graph(
        nodes,
        "matcher_loftr",
        [f32("image0", [1, 1, S, S]), f32("image1", [1, 1, S, S])],
        [f32("keypoints0", [n, 2]), f32("keypoints1", [n, 2]), f32("confidence", [n])],
    )
    return save(graph, "matcher_loftr.onnx")


def matcher_lightglue():
    """LightGlue-style: kpts0 [1,N,2], kpts1 [1,N,2] (int64), matches0 [M,2] (indices), mscores0 [M].
    kpts1 lists the same grid in reverse order, moved right by 10 x (mean(image1) - mean(image0)),
    so match i pairs kpts0[i] with kpts1[N-1-i]; every other point is left unmatched."""
    kp = grid_points()
    n = kp.shape[0]
    idx = np.arange(0, n, 2, dtype=np.int64)
    nodes = [
        const("grid", kp.reshape(1, n, 2)),
        const("grid_rev", kp[::-1].copy().reshape(1, n, 2)),
        const("gain_x", np.array([10.0, 0.0], dtype=np.float32)),
        const("matches", np.stack([idx, n - 1 - idx], axis=1)),
        const("scores", np.full(idx.shape[0], 0.8, dtype=np.float32)),
        helper.make_node("ReduceMean", ["image0"], ["m0"], axes=[0, 1, 2, 3], keepdims=0),
        helper.make_node("ReduceMean", ["image1"], ["m1"], axes=[0, 1, 2, 3], keepdims=0),
        helper.make_node("Sub", ["m1", "m0"], ["dm"]),
        helper.make_node("Mul", ["gain_x", "dm"], ["shift"]),
        helper.make_node("Add", ["grid_rev", "shift"], ["k1"]),
        helper.make_node("Round", ["k1"], ["k1r"]),
        helper.make_node("Cast", ["grid"], ["kpts0"], to=TensorProto.INT64),
        helper.make_node("Cast", ["k1r"], ["kpts1"], to=TensorProto.INT64),
        helper.make_node("Identity", ["matches"], ["matches0"]),
        helper.make_node("Identity", ["scores"], ["mscores0"]),
    ]
    m = idx.shape[0]
    graph = helper.make_graph(
        nodes,
        "matcher_lightglue",
        [f32("image0", [1, 1, S, S]), f32("image1", [1, 1, S, S])],
        [i64("kpts0", [1, n, 2]), i64("kpts1", [1, n, 2]), i64("matches0", [m, 2]), f32("mscores0", [m])],
    )
    return save(graph, "matcher_lightglue.onnx")


def main():
    rng = np.random.default_rng(7)
    sessions = {
        "seg_encoder.onnx": segmenter_encoder(),
        "seg_decoder.onnx": segmenter_decoder(),
        "seg_decoder_sam.onnx": segmenter_decoder_sam(),
        "propagator.onnx": propagator(),
        "matcher_loftr.onnx": matcher_loftr(),
        "matcher_lightglue.onnx": matcher_lightglue(),
    }
    reference = {}
    for file, session in sessions.items():
        feeds = {}
        for inp in session.get_inputs():
            shape = [d if isinstance(d, int) else POINTS for d in inp.shape]
            if inp.name == "point_coords":
                value = rng.integers(0, S, size=shape).astype(np.float32)
            elif inp.name == "point_labels":
                value = np.array([[1, 0, 1, -1]], dtype=np.float32)
            elif inp.name == "orig_im_size":
                value = np.array([48, 64], dtype=np.float32)
            else:
                # Multiples of 1/64 are exact in float32 and short in JSON.
                value = (rng.integers(-64, 65, size=shape) / 64).astype(np.float32)
            feeds[inp.name] = value
        outputs = session.run(None, feeds)
        reference[file] = {
            "inputs": [{"name": k, "shape": list(v.shape), "data": [float(x) for x in v.ravel()]} for k, v in feeds.items()],
            "outputs": [
                {"name": o.name, "shape": list(v.shape), "data": [float(f"{x:.6g}") for x in v.ravel()]}
                for o, v in zip(session.get_outputs(), outputs)
            ],
        }
    (HERE / "reference.json").write_text(json.dumps(reference) + "\n")
    print("wrote", ", ".join(sessions), "and reference.json to", HERE)


if __name__ == "__main__":
    main()
