"""A run repeats exactly from process to process: same frames, same seed, same boxes, bit for bit.

Any operation whose rounding depends on where its arrays lie in memory breaks this (the scale
filter's ``cv2.magnitude`` once did: its last bit followed the buffer's alignment, and the tracker
amplifies one bit into other boxes a few frames later), and ``eval`` results could then not be
reproduced. Two fresh interpreters track the same generated clip with both zoo presets."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

SCRIPT = r"""
import json, sys
import numpy as np
from comet_tracker import load_tracker
from comet_tracker.data.synthetic import SynthConfig, make_sequence

seq = make_sequence(SynthConfig(width=960, height=540), seed=4, frames=24)
frames = [seq.loader(i) for i in range(len(seq))]
junk = [np.empty(int(sys.argv[1]) + k) for k in range(7)]  # a different heap layout in each process
out = {}
for model in ("comet-lite0", "comet-lite0-fast"):
    t = load_tracker(model, seed=0)
    t.initialize(frames[0], seq.boxes[0])
    out[model] = [[float(v) for v in t.track(f).box] + [t.state.classifier.num_stored] for f in frames[1:]]
print(json.dumps(out))
"""


@pytest.mark.slow
def test_two_processes_track_a_clip_to_the_same_bits():
    runs = []
    for k, hashseed in ((1, "1"), (37, "2")):
        env = {**os.environ, "PYTHONHASHSEED": hashseed}
        res = subprocess.run([sys.executable, "-c", SCRIPT, str(k)], capture_output=True, text=True, env=env, timeout=600)
        assert res.returncode == 0, res.stderr[-2000:]
        runs.append(json.loads(res.stdout.strip().splitlines()[-1]))
    for model in runs[0]:
        assert runs[0][model] == runs[1][model], model
