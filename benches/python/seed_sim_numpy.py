#!/usr/bin/env python3
"""What a Python user's equivalent of nxtbal's hot path costs: the seed's model and actuator,
Euler at 0.1 ms for 10 s, the whole swarm (156 particles) vectorised with numpy per step.
Prints nanoseconds per particle-step. Run: python3 benches/python/seed_sim_numpy.py"""
import time

import numpy as np

g, l, m, M = 9.81, 0.11125, 652.039032, 28.3495231
a21, b2 = m * g * l / (2 * m * l**2), M * l / (2 * m * l**2)
deg2m = 81.6 * np.pi / 360 / 1000
amax, vmax = 200 * deg2m, 900 * deg2m
dt, steps, n = 1e-4, 100_000, 156
rng = np.random.default_rng(1)
k1, k2 = rng.uniform(0, 25000, n), rng.uniform(0, 1000, n)
th, om, v = np.full(n, 1e-4), np.zeros(n), np.zeros(n)
t0 = time.perf_counter()
for _ in range(steps):
    a = np.clip(-(k1 * th + k2 * om), -amax, amax)
    a_out = np.where(np.abs(v) >= vmax, 0.0, a)
    th, om, v = th + dt * om, om + dt * (a21 * th + b2 * a_out), v + dt * a
elapsed = time.perf_counter() - t0
print(f"numpy, {n} particles x {steps} steps: {elapsed:.2f} s, {elapsed / (n * steps) * 1e9:.1f} ns per particle-step")
