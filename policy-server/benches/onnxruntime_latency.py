"""Latency of a bundle under onnxruntime, to compare with the policy server's tract engine.

Run with:
    hcswarm models fixture --out /tmp/fx --task rendezvous
    python3 policy-server/benches/onnxruntime_latency.py /tmp/fx

Needs `pip install onnxruntime numpy`; nothing in the build or tests needs it.
"""
import json
import sys
import time

import numpy as np
import onnxruntime as ort


def percentile(times, q):
    times = sorted(times)
    return times[round((len(times) - 1) * q)] * 1e6


def main(bundle):
    manifest = json.load(open(f"{bundle}/manifest.json"))
    d, h = manifest["observation"]["size"], manifest["history"]
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    actor = ort.InferenceSession(f"{bundle}/actor.onnx", opts, providers=["CPUExecutionProvider"])
    consensus = None
    if manifest.get("consensus"):
        consensus = ort.InferenceSession(f"{bundle}/consensus.onnx", opts, providers=["CPUExecutionProvider"])
    obs = np.sin(np.arange(d, dtype=np.float32) * 0.37).reshape(1, d).astype(np.float32)
    hist = np.repeat(obs[:, None, :], h, axis=1)

    def infer(o, hh):
        feeds = {"obs": o}
        if consensus is not None:
            c, _ = consensus.run(None, {"obs_history": hh})
            feeds["consensus"] = c
        return actor.run(None, feeds)[0]

    for _ in range(200):
        infer(obs, hist)
    times = []
    for _ in range(5000):
        t = time.perf_counter()
        infer(obs, hist)
        times.append(time.perf_counter() - t)
    o100, h100 = np.repeat(obs, 100, axis=0), np.repeat(hist, 100, axis=0)
    start, n = time.perf_counter(), 0
    while time.perf_counter() - start < 2.0:
        infer(o100, h100)
        n += 100
    label = "consensus + actor" if consensus is not None else "actor only"
    print(f"| onnxruntime {ort.__version__}, {label} | {percentile(times, 0.5):.1f} | {percentile(times, 0.99):.1f} | {n / (time.perf_counter() - start):.3e} |")


if __name__ == "__main__":
    main(sys.argv[1])
