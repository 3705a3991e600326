"""Bundles from PyTorch: ONNX graphs exported by `torch.onnx.export` into a bundle."""

from __future__ import annotations

import os

import numpy as np

from hcswarm import _hcswarm


def import_bundle(
    actor: str | os.PathLike,
    out: str | os.PathLike,
    task: str,
    name: str,
    version: str = "1",
    consensus: str | os.PathLike | None = None,
    agents: int | None = None,
    classes: int = 4,
    stride: int | None = None,
    parity: bool = True,
    samples: int = 64,
    seed: int = 0,
    verbose: bool = True,
) -> dict:
    """Imports `actor` (inputs `obs` [batch, obs_dim] and, with a consensus, `consensus`
    [batch, C]; output `action` [batch, 2]) and an optional `consensus` model (input
    `obs_history` [batch, H, obs_dim]; outputs `consensus` [batch, C] and `classes`
    [batch, layers]) into the bundle directory `out`.

    The graphs are checked against the task's observation layout and the action size,
    their operators against what tract runs, and the bundle is loaded as the policy server
    loads it. With `parity` and onnxruntime installed, `samples` random observations are run
    through onnxruntime and tract and the largest difference is reported (and printed when
    `verbose`). Returns the manifest, with `parity` added when it ran.
    """
    manifest = _hcswarm.import_bundle(
        os.fspath(actor),
        os.fspath(out),
        task,
        name,
        version=version,
        consensus=None if consensus is None else os.fspath(consensus),
        agents=agents,
        classes=classes,
        stride=stride,
    )
    if parity:
        try:
            import onnxruntime  # noqa: F401
        except ImportError:
            if verbose:
                print("onnxruntime is not installed: no parity run (pip install onnxruntime)")
            return manifest
        manifest["parity"] = parity_run(out, manifest, actor, consensus, samples, seed)
        if verbose:
            p = manifest["parity"]
            print(
                f"parity of tract against onnxruntime on {p['samples']} observations: "
                f"largest action difference {p['max_abs_action_diff']:.2e}"
                + ("" if p["classes_equal"] is None else f", classes equal: {p['classes_equal']}")
            )
    return manifest


def parity_run(out, manifest: dict, actor, consensus, samples: int = 64, seed: int = 0) -> dict:
    """Runs `samples` random observations (and histories) through onnxruntime and through
    tract (the bundle in `out`); the largest difference of the actions."""
    import onnxruntime as ort

    rng = np.random.default_rng(seed)
    d = manifest["observation"]["size"]
    obs = rng.normal(size=(samples, d)).astype(np.float32)
    options = ort.SessionOptions()
    options.log_severity_level = 3
    run = lambda path, feeds: ort.InferenceSession(  # noqa: E731
        os.fspath(path), options, providers=["CPUExecutionProvider"]
    ).run(None, feeds)
    history = None
    feeds = {"obs": obs}
    classes_equal = None
    if consensus is not None:
        h = manifest["history"]
        history = rng.normal(size=(samples, h, d)).astype(np.float32)
        history[:, 0] = obs
        c_att, classes = run(consensus, {"obs_history": history})
        feeds["consensus"] = c_att.astype(np.float32)
    (reference,) = run(actor, feeds)
    ours = _hcswarm.infer(os.fspath(out), obs, history)
    if consensus is not None:
        classes_equal = bool(np.array_equal(ours["classes"], classes.astype(np.int64)))
    return {
        "samples": samples,
        "max_abs_action_diff": float(np.max(np.abs(ours["action"] - reference))),
        "classes_equal": classes_equal,
    }
