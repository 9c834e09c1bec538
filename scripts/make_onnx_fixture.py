#!/usr/bin/env python3
"""Write the small image + text ONNX model and its tokenizer that test the `onnx` feature source.

The model stands in for a user's own export of a grounded detector (GLIP, GroundingDINO): it takes
an image `pixel_values` (1, 3, 56, 96) NCHW float32 and a prompt as `input_ids` / `attention_mask`
(1, T) int64, and fuses them in an intermediate map:

    feat  = Relu(Conv3x3/2(pixel_values))                     (1, 8, 28, 48)
    text  = masked mean over tokens of Embedding(input_ids)   (1, 8) → (1, 8, 1, 1)
    fused = feat + text      (node "fuse/add": the tap the tests read)
    score = GlobalAveragePool(fused)                          (1, 8, 1, 1), the graph output

so the tap depends on both the pixels and the prompt. Weights are fixed formulas (no random
state), so the file is the same on every run. The tokenizer is a lower-casing word-level
`tokenizer.json` over the paper's prompt words.

Needs the `onnx` package (scripts/setup-assets.sh installs it into .assets/venv):
    .assets/venv/bin/python scripts/make_onnx_fixture.py [OUT_DIR]
OUT_DIR defaults to crates/madiff-vision/tests/fixtures.
"""

import json
import os
import sys

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
OUT = sys.argv[1] if len(sys.argv) > 1 else os.path.join(REPO, "crates", "madiff-vision", "tests", "fixtures")
VOCAB = ["[UNK]", "[PAD]", "hand", ",", "which", "is", "cutting", "opening", "taking"]
C = 8


def weights():
    k = np.arange(C * 3 * 3 * 3, dtype=np.float32).reshape(C, 3, 3, 3)
    conv_w = np.sin(0.7 * k + 0.3).astype(np.float32) * 0.5
    conv_b = np.linspace(-0.1, 0.1, C, dtype=np.float32)
    e = np.arange(len(VOCAB) * C, dtype=np.float32).reshape(len(VOCAB), C)
    embed = np.cos(0.37 * e + 1.1).astype(np.float32)
    return conv_w, conv_b, embed


def model():
    conv_w, conv_b, embed = weights()
    inits = [
        numpy_helper.from_array(conv_w, "conv_w"),
        numpy_helper.from_array(conv_b, "conv_b"),
        numpy_helper.from_array(embed, "embed"),
        numpy_helper.from_array(np.array([1], dtype=np.int64), "axis1"),
        numpy_helper.from_array(np.array([2], dtype=np.int64), "axis2"),
        numpy_helper.from_array(np.array([2, 3], dtype=np.int64), "axes23"),
    ]
    nodes = [
        helper.make_node("Conv", ["pixel_values", "conv_w", "conv_b"], ["conv"], name="image/conv",
                         kernel_shape=[3, 3], strides=[2, 2], pads=[1, 1, 1, 1]),
        helper.make_node("Relu", ["conv"], ["feat"], name="image/relu"),
        helper.make_node("Gather", ["embed", "input_ids"], ["tok"], name="text/embed", axis=0),
        helper.make_node("Cast", ["attention_mask"], ["maskf"], name="text/cast", to=TensorProto.FLOAT),
        helper.make_node("Unsqueeze", ["maskf", "axis2"], ["mask_t"], name="text/mask"),
        helper.make_node("Mul", ["tok", "mask_t"], ["tok_m"], name="text/mul"),
        helper.make_node("ReduceSum", ["tok_m", "axis1"], ["tok_sum"], name="text/sum", keepdims=0),
        helper.make_node("ReduceSum", ["maskf", "axis1"], ["count"], name="text/count", keepdims=1),
        helper.make_node("Div", ["tok_sum", "count"], ["text"], name="text/mean"),
        helper.make_node("Unsqueeze", ["text", "axes23"], ["text4"], name="text/expand"),
        helper.make_node("Add", ["feat", "text4"], ["fused"], name="fuse/add"),
        helper.make_node("GlobalAveragePool", ["fused"], ["score"], name="head/pool"),
    ]
    graph = helper.make_graph(
        nodes,
        "prompted",
        [
            helper.make_tensor_value_info("pixel_values", TensorProto.FLOAT, [1, 3, 56, 96]),
            helper.make_tensor_value_info("input_ids", TensorProto.INT64, [1, "tokens"]),
            helper.make_tensor_value_info("attention_mask", TensorProto.INT64, [1, "tokens"]),
        ],
        [helper.make_tensor_value_info("score", TensorProto.FLOAT, [1, C, 1, 1])],
        inits,
    )
    m = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)], producer_name="madiff-fixture")
    m.ir_version = 8
    onnx.checker.check_model(m)
    return m


def tokenizer():
    return {
        "version": "1.0",
        "truncation": None,
        "padding": None,
        "added_tokens": [],
        "normalizer": {"type": "Lowercase"},
        "pre_tokenizer": {"type": "Whitespace"},
        "post_processor": None,
        "decoder": None,
        "model": {"type": "WordLevel", "vocab": {w: i for i, w in enumerate(VOCAB)}, "unk_token": "[UNK]"},
    }


def main():
    os.makedirs(OUT, exist_ok=True)
    onnx.save(model(), os.path.join(OUT, "prompted.onnx"))
    with open(os.path.join(OUT, "prompted_tokenizer.json"), "w") as f:
        json.dump(tokenizer(), f, indent=1, sort_keys=True)
        f.write("\n")
    print(f"wrote {OUT}/prompted.onnx and prompted_tokenizer.json")


if __name__ == "__main__":
    main()
