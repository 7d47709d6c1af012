"""One-off (sixteenth session; no test). paths.py RUN [N]: path length per U<-U leg, horizontal / vertical, vs straight distance."""
import sys
import numpy as np
from aster_jax import evaluate as ev, tracks as tr
run = sys.argv[1]; n = int(sys.argv[2]) if len(sys.argv) > 2 else 100
policy, cfg, _ = ev.load_eval_policy(run)
cfg = ev.paper_sampler(cfg)
tracks = ev.random_tracks(n, 10, cfg, seed=2)
res = ev.evaluate_tracks(policy, tracks, ev.eval_env_config(cfg, tracks=tracks), record=True)
H, V, S, DZ, T, vmax, vgate = [], [], [], [], [], [], []
for t, f, m in zip(tracks, res.flights, res.metrics):
    x = np.asarray(f.x_q); inv = np.asarray(tr.is_inverted(t.rot))
    gt = [g for g in m["gate_time_s"] if g == g and g is not None]
    idx = [int(round(g / 0.01)) for g in gt]
    for i in range(1, len(idx)):
        if inv[i] or inv[i - 1]: continue
        seg = x[idx[i - 1]:idx[i] + 1]; d = np.diff(seg, axis=0)
        H.append(np.linalg.norm(d[:, :2], axis=1).sum()); V.append(np.abs(d[:, 2]).sum())
        S.append(np.linalg.norm(t.pos[i] - t.pos[i - 1])); DZ.append(abs(t.pos[i, 2] - t.pos[i - 1, 2]))
        T.append(gt[i] - gt[i - 1])
        v = np.linalg.norm(np.diff(seg, axis=0), axis=1) / 0.01; vmax.append(v.max()); vgate.append(v[-1])
H, V, S, DZ, T = map(np.asarray, (H, V, S, DZ, T))
print(f"U<-U legs {len(T)}: time {T.mean():.2f} s, straight {S.mean():.2f} m (|dz| {DZ.mean():.2f}), horizontal path {H.mean():.2f} m, vertical path {V.mean():.2f} m, speed at gate {np.mean(vgate):.2f}, max {np.mean(vmax):.2f} m/s")
