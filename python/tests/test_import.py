"""ONNX graphs built with the `onnx` package's own helpers (independent of hcswarm's ONNX
writer) imported into bundles, run by tract and by onnxruntime, and refused when they do not
fit the bundle contract, with what to change."""

import json

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper, numpy_helper

import hcswarm

TASK = "rendezvous"
D = hcswarm.observation_size(TASK)
RNG = np.random.default_rng(4)


def weights(name, *shape, scale=0.3):
    return numpy_helper.from_array((RNG.normal(size=shape) * scale).astype(np.float32), name)


def save(graph, path, opset=17):
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", opset)])
    onnx.checker.check_model(model)
    onnx.save(model, path)
    return path


def actor_graph(path, consensus=0, obs_name="obs", batch="batch", opset=17, op="Tanh"):
    inputs = [helper.make_tensor_value_info(obs_name, TensorProto.FLOAT, [batch, D])]
    nodes = [
        helper.make_node("MatMul", [obs_name, "w1"], ["h"]),
        helper.make_node("Add", ["h", "b1"], ["z"]),
        helper.make_node("Relu", ["z"], ["r"]),
    ]
    init = [weights("w1", D, 16), weights("b1", 16), weights("w2", 16, 2)]
    last = "r"
    if consensus:
        inputs.append(helper.make_tensor_value_info("consensus", TensorProto.FLOAT, [batch, consensus]))
        init.append(weights("wc", consensus, 16))
        nodes += [
            helper.make_node("MatMul", ["consensus", "wc"], ["hc"]),
            helper.make_node("Add", ["r", "hc"], ["rc"]),
        ]
        last = "rc"
    nodes += [
        helper.make_node("MatMul", [last, "w2"], ["o"]),
        helper.make_node(op, ["o"], ["action"]),
    ]
    graph = helper.make_graph(
        nodes, "actor", inputs,
        [helper.make_tensor_value_info("action", TensorProto.FLOAT, [batch, 2])], init,
    )
    return save(graph, path, opset)


def consensus_graph(path, h=5, c=8, layers=3, k=4):
    """`consensus` = tanh(flatten(history) W), `classes` = argmax of each of the first
    `layers` rows' class scores."""
    graph = helper.make_graph(
        [
            helper.make_node("Flatten", ["obs_history"], ["flat"], axis=1),
            helper.make_node("MatMul", ["flat", "wf"], ["pre"]),
            helper.make_node("Tanh", ["pre"], ["consensus"]),
            helper.make_node("MatMul", ["obs_history", "wk"], ["scores"]),
            helper.make_node("Slice", ["scores", "starts", "ends", "axes"], ["layer_scores"]),
            helper.make_node("ArgMax", ["layer_scores"], ["classes"], axis=2, keepdims=0),
        ],
        "consensus",
        [helper.make_tensor_value_info("obs_history", TensorProto.FLOAT, ["batch", h, D])],
        [
            helper.make_tensor_value_info("consensus", TensorProto.FLOAT, ["batch", c]),
            helper.make_tensor_value_info("classes", TensorProto.INT64, ["batch", layers]),
        ],
        [
            weights("wf", h * D, c),
            weights("wk", D, k),
            numpy_helper.from_array(np.array([0], np.int64), "starts"),
            numpy_helper.from_array(np.array([layers], np.int64), "ends"),
            numpy_helper.from_array(np.array([1], np.int64), "axes"),
        ],
    )
    return save(graph, path)


def test_an_actor_round_trips_and_tract_agrees_with_onnxruntime(tmp_path):
    actor = actor_graph(tmp_path / "actor.onnx")
    out = tmp_path / "bundle"
    manifest = hcswarm.import_bundle(actor, out, TASK, "torch-rdv", agents=3, verbose=False)
    assert manifest["algorithm"] == "mappo" and manifest["observation"]["size"] == D
    assert manifest["hyperparameters"]["agents"] == 3
    written = json.loads((out / "manifest.json").read_text())
    assert set(written["files"]) == {"actor.onnx"} and len(written["files"]["actor.onnx"]) == 64
    assert manifest["parity"]["max_abs_action_diff"] < 1e-5


def test_a_consensus_and_its_actor_round_trip(tmp_path):
    consensus = consensus_graph(tmp_path / "consensus.onnx")
    actor = actor_graph(tmp_path / "actor.onnx", consensus=8)
    manifest = hcswarm.import_bundle(
        actor, tmp_path / "bundle", TASK, "torch-hc", consensus=consensus, verbose=False
    )
    assert manifest["algorithm"] == "hcmarl" and manifest["history"] == 5
    assert manifest["consensus"]["size"] == 8 and manifest["consensus"]["layers"] == 3
    assert manifest["parity"]["max_abs_action_diff"] < 1e-5
    assert manifest["parity"]["classes_equal"]


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(obs_name="x"), "input_names"),
        (dict(batch=1), "dynamic_axes"),
        (dict(op="Erf", opset=17), None),
        (dict(opset=23), "opset"),
    ],
)
def test_an_export_that_does_not_fit_is_refused_with_what_to_change(tmp_path, kwargs, message):
    actor = actor_graph(tmp_path / "actor.onnx", **kwargs)
    out = tmp_path / "bundle"
    if message is None:
        # tract runs Erf: such a graph imports.
        hcswarm.import_bundle(actor, out, TASK, "ok", verbose=False)
        return
    with pytest.raises(ValueError, match=message):
        hcswarm.import_bundle(actor, out, TASK, "refused", verbose=False)
    assert not (out / "manifest.json").exists(), "nothing written"


def test_an_observation_size_of_another_task_is_refused(tmp_path):
    actor = actor_graph(tmp_path / "actor.onnx")
    other = "navigation" if hcswarm.observation_size("navigation") != D else "predator-prey"
    with pytest.raises(ValueError, match="the task needs"):
        hcswarm.import_bundle(actor, tmp_path / "b", other, "wrong", verbose=False)
