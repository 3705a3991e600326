"""Batched-environment steps per second from Python, B = 1, 64, 1024 and N = 5.

Run with: python python/bench/bench_batched.py [task] [agents] [seconds]

Beside it, in the same session: `cargo bench -p hcswarm-sim --bench env_throughput` (the Rust
BatchedEnv) and, where VMAS is installed, the VMAS anchor on CPU. Prints one Markdown row
per batch size: env-steps/s (environments stepped per second) and agent-steps/s.
"""

import sys
import time

import numpy as np

import hcswarm


def measure(task, agents, batch, seconds, safety=False):
    env = hcswarm.BatchedEnv(task, agents, num_envs=batch, seed=1, safety=safety)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, size=(16, batch, agents, 2)).astype(np.float32)
    for k in range(3):
        env.step(actions[k])
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        env.step(actions[steps % 16])
        steps += 1
    elapsed = time.perf_counter() - start
    return steps * batch / elapsed


def main():
    task = sys.argv[1] if len(sys.argv) > 1 else "navigation"
    agents = int(sys.argv[2]) if len(sys.argv) > 2 else 5
    seconds = float(sys.argv[3]) if len(sys.argv) > 3 else 5.0
    print(f"hcswarm {hcswarm.__version__} from Python: {task}, N = {agents}, {seconds:.0f} s per row")
    print("| B | env-steps/s | agent-steps/s |")
    print("|---|---|---|")
    for batch in (1, 64, 1024):
        rate = measure(task, agents, batch, seconds)
        print(f"| {batch} | {rate:,.0f} | {rate * agents:,.0f} |")


if __name__ == "__main__":
    main()
