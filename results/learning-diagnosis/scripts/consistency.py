"""Offline: from a signal-raw CSV, the consistency of r+ - r- across disjoint scenario sets
(correlation over directions), for the raw reward, its continuous part (failure penalty
removed), and per-scenario centered ranks. Pure Python.
usage: python3 consistency.py signal-raw-<tag>.csv"""
import csv, random, sys, statistics as st
rows = list(csv.DictReader(open(sys.argv[1])))
dirs = sorted({int(r["direction"]) for r in rows})
scs = sorted({r["scenario"] for r in rows})
R = {}
for r in rows:
    R[(int(r["direction"]), int(r["sign"]), r["scenario"])] = (float(r["reward"]), r["failed"] == "1")
def value(kind):
    v = {}
    for s in scs:
        keys = [(d, g, s) for d in dirs for g in (1, -1)]
        if kind == "raw":
            for k in keys: v[k] = R[k][0]
        elif kind == "continuous":
            for k in keys: v[k] = R[k][0] + (10000.0 if R[k][1] else 0.0)
        elif kind == "failed":
            for k in keys: v[k] = -1.0 if R[k][1] else 0.0
        elif kind == "ranks":
            order = sorted(keys, key=lambda k: R[k][0])
            for i, k in enumerate(order): v[k] = i / (len(order) - 1) - 0.5
    return v
def corr(a, b):
    ma, mb = st.fmean(a), st.fmean(b)
    sab = sum((x - ma) * (y - mb) for x, y in zip(a, b))
    saa = sum((x - ma) ** 2 for x in a); sbb = sum((y - mb) ** 2 for y in b)
    return sab / (saa * sbb) ** 0.5 if saa > 0 and sbb > 0 else float("nan")
rng = random.Random(15006)
print("kind,m,mean_corr,sd_corr")
for kind in ("raw", "continuous", "failed", "ranks"):
    v = value(kind)
    for m in (1, 4, 12, 18):
        cs = []
        for _ in range(300):
            both = rng.sample(scs, 2 * m); a, b = both[:m], both[m:]
            da = [sum(v[(d, 1, s)] - v[(d, -1, s)] for s in a) for d in dirs]
            db = [sum(v[(d, 1, s)] - v[(d, -1, s)] for s in b) for d in dirs]
            c = corr(da, db)
            if c == c: cs.append(c)
        print(f"{kind},{m},{st.fmean(cs):.3f},{st.pstdev(cs):.3f}")
