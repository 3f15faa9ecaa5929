"""Re-measure the thesis table under the issue's physics (issue 13 item 5, no recalibration).

Every scene of ``torchbundle/conf/experiment/thesis/`` is composed through the command line's
config (so its lattice, loads, K and bc are the scene's own), then switched to the mesh-free
physics: ``material.scaling=per_length``, ``material.cut=achiral`` and the per-length coefficients
equivalent to the calibrated per-node ones **at the calibration's n0 = 12** (docs/model-physics.md
§1-2), held fixed at every n:

* ``c1`` and the distributed loads ``np, ny, nz, nrot`` times ``n0 / L``;
* springs ``(k, k_diag) = thesis_equivalent(K, K, d0, L / n0)`` at the lattice's radial/row spacing
  ``d0`` (axisymmetric ``radius / l``, Cartesian ``width / (m - 1)``);
* bending, the axial load and ``c3`` unchanged (already per-length consistent / end terms).

``--clamp joint`` (default) uses the O(1/n²) ``ClampedJoint`` for every clamped end
(``bc.clamp=joint``); ``--clamp penalty`` keeps the thesis's ``Clamped(c3)``, whose clamped length
``L − r`` depends on n. Each (scene, n, clamp) is one model and seeds 0-5 are its starts
(``model.initial_state(seed, 0.05)``, the CLI's); each seed is solved by ``tb.minimize`` with the
certificate (``--method batched``, the default: the six seeds in one batch, then certified; measured 68 s against 140 s for ``auto`` seed by seed on fig8_3 at n = 12, same minima).
The label is ``tb.analysis.classify``'s. Positions are saved (``results/remeasure/*.npz``), so
``--reclassify`` relabels every row without solving again.

    OMP_NUM_THREADS=1 python experiments/calibration/remeasure.py --ns 12 [--scenes fig8_3_torsional]
    OMP_NUM_THREADS=1 python experiments/calibration/remeasure.py --reclassify
    python experiments/calibration/remeasure.py --table        # the markdown table of docs/calibration.md

Resumable: rows already in ``results/remeasure.json`` (same scene, n, clamp, seed, method) are skipped.
"""
from __future__ import annotations

import argparse
import collections
import importlib.util
import json
import math
import pathlib
import time

import numpy as np
import torch
from hydra import compose, initialize_config_dir

import torchbundle as tb
from torchbundle.app import cli
from torchbundle.energy.springs import thesis_equivalent

HERE = pathlib.Path(__file__).resolve().parent
RESULTS = HERE / "results" / "remeasure.json"
STATES = HERE / "results" / "remeasure"
DIRECT = False  # --direct: the command line's defaults as they are
N0 = tb.defaults.THESIS_N  # the calibration's n (12)
THESIS = cli.CONF_DIR / "experiment" / "thesis"
SCENES = sorted(p.stem for p in THESIS.glob("*.yaml"))
# The N_p = 0.2 breakthrough onset (thesis 8.2.2: "an increasing lateral load from 0.61 to 0.64 to a
# bundle under a pinching load of 0.2"): the 5x15 scene of 8.7 at N_p = 0.2 (per node, converted as
# above) and N_x = 0.55 ... 0.8. ``--scenes onset`` runs them.
ONSET = {f"np02_nx{nx:.2f}": ("fig8_7_breakthrough", ["loads.np=0.2", f"loads.nx={nx}"])
         for nx in (0.55, 0.6, 0.65, 0.7, 0.8)}

_spec = importlib.util.spec_from_file_location("calibration_measures", HERE / "measures.py")
CM = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(CM)

# The thesis's behaviour of each figure (issue 13 item 5), as a test of one seed's row.
BEHAVIOUR = {
    "fig6_1_pinched": ("pinched", lambda r: r["label"] == "pinched"),
    "fig8_1_pinched": ("pinched", lambda r: r["label"] == "pinched"),
    "fig6_4_internal": ("internal buckling", lambda r: r["label"] == "internal_buckling"),
    **{s: ("breakthrough", lambda r: r["label"] == "breakthrough")
       for s in ("fig6_5_breakthrough", "fig6_6_breakthrough", "fig8_6_breakthrough", "fig8_7_breakthrough")},
    "fig8_3_torsional": ("torsional, alternating rings",
                         lambda r: r["label"] == "torsional_buckling" and r["alternating"]),
    **{s: ("torsional, one sense", lambda r: r["label"] == "torsional_buckling" and r["one_sense"])
       for s in ("fig8_4_torsional", "fig8_5_torsional")},
    **{s: ("rotated", lambda r: r["label"] == "rotated") for s in ("fig6_7_rotation", "fig6_8_rotation",
                                                                   "fig6_9_rotation")},
    # thesis 6.2: "significant divergence of the filaments at the end point" (6.10-6.11), which
    # K = 1e-3 reduces (6.12, compared seed by seed with 6.11 in the table)
    "fig6_11_divergence": ("end divergence (spread > 1.1)", lambda r: r["end_spread"] > 1.1),
    "fig6_12_stiff_springs": ("divergence reduced (spread < 6.11's, same seed)", None),
    **{s: ("breakthrough (N_p = 0.2 onset)", lambda r: r["label"] == "breakthrough") for s in ONSET},
}


ORDER = SCENES + list(ONSET)


def make_cfg(overrides):
    with initialize_config_dir(config_dir=str(cli.CONF_DIR), version_base=None):
        return compose(config_name="config", overrides=list(overrides))


# The per-node calibration this script converts (the command line's defaults until the
# recalibration of docs/calibration.md): conf/material/thesis_per_node.yaml (tb.defaults.THESIS_PER_NODE),
# which brings the bundle lengths it was calibrated with, and the two scenes' own per-node K.
PER_NODE_LENGTH = {**tb.defaults.THESIS_PER_NODE.lattice_length, "fig6_4_internal": 3.2}
PER_NODE_K = {"fig6_11_divergence": 1e-4, "fig6_12_stiff_springs": 1e-3}


def lattice_kind(cfg) -> str:
    return "cartesian" if "Cartesian" in str(cfg.lattice._target_) else "axisymmetric"


def per_node_overrides(scene: str) -> list[str]:
    """The overrides that rebuild the 2026 per-node calibration of thesis ``scene``:
    ``material=thesis_per_node`` (so the scenes' ``${tb_per_node:v}`` loads stay ``v`` per node),
    its length and, for 6.11/6.12, their per-node K."""
    L = PER_NODE_LENGTH.get(scene) or PER_NODE_LENGTH[lattice_kind(make_cfg([f"experiment=thesis/{scene}"]))]
    k = [f"material.k={PER_NODE_K[scene]}", "material.k_diag=null"] if scene in PER_NODE_K else []
    return ["material=thesis_per_node", f"lattice.length={L}", *k]


def direct_overrides(scene: str, n: int, clamp: str) -> tuple[list[str], dict]:
    """The scene as the command line's defaults build it (``--direct``), only ``n`` and the clamp set."""
    thesis, extra = ONSET.get(scene, (scene, []))
    extra = [e if not e.startswith("loads.np=") else "loads.np=${tb_per_node:" + e.split("=")[1] + "}"
             for e in extra]
    ov = [f"experiment=thesis/{thesis}", *extra, f"lattice.n={n}", f"bc.clamp={clamp}", "render=off"]
    cfg = make_cfg(ov)
    lat, mat, loads = cfg.lattice, cfg.material, cfg.loads
    kind = lattice_kind(cfg)
    coef = dict(k=float(mat.k), k_diag=None if mat.k_diag is None else float(mat.k_diag), c1=float(mat.c1),
                c2=float(mat.c2), np=float(loads.np), ny=float(loads.ny), nz=float(loads.nz),
                nrot=float(loads.nrot), nx=float(loads.nx), L=float(lat.length), kind=kind)
    return ov, coef


def per_length_overrides(scene: str, n: int, clamp: str) -> tuple[list[str], dict]:
    """The overrides that turn the thesis scene into its per-length, achiral twin at ``n``."""
    if DIRECT:
        return direct_overrides(scene, n, clamp)
    thesis, extra = ONSET.get(scene, (scene, []))
    base = make_cfg([f"experiment=thesis/{thesis}", *extra, *per_node_overrides(thesis)])
    lat, mat, loads = base.lattice, base.material, base.loads
    L = float(lat.length)
    kind = lattice_kind(base)
    d0 = float(lat.width) / (int(lat.m) - 1) if kind == "cartesian" else float(lat.radius) / int(lat.l)
    K = float(mat.k)
    kd_node = float(mat.k_diag) if mat.k_diag is not None else K
    k, kd = thesis_equivalent(K, kd_node, d0, L / N0)
    f = N0 / L
    coef = dict(k=k, k_diag=kd, c1=float(mat.c1) * f, np=float(loads.np) * f, ny=float(loads.ny) * f,
                nz=float(loads.nz) * f, nrot=float(loads.nrot) * f, nx=float(loads.nx), L=L, d0=d0,
                K_node=K, kind=kind)
    ov = [f"experiment=thesis/{thesis}", f"lattice.length={L}", f"lattice.n={n}", "material.scaling=per_length",
          "material.cut=achiral",
          f"material.k={k!r}", f"material.k_diag={kd!r}", f"material.c1={coef['c1']!r}",
          f"loads.np={coef['np']!r}", f"loads.ny={coef['ny']!r}", f"loads.nz={coef['nz']!r}",
          f"loads.nrot={coef['nrot']!r}", f"loads.nx={coef['nx']!r}", f"bc.clamp={clamp}", "render=off"]
    return ov, coef


def one_sense(signs) -> bool:
    nz = [s for s in signs if s != 0]
    return len(nz) >= 2 and len(set(nz)) == 1


def measure_rows(model, x, clsf, res, seeds, extra):
    lat = model.lattice
    spread = CM.end_spread(x, lat)
    rot = CM.end_rotation(x, lat)
    short = CM.end_shortening(x, lat)
    pinch = CM.pinch_depth(x, lat)
    rows = []
    status = res.status if isinstance(res.status, list) else [res.status]
    for i, s in enumerate(seeds):
        m = clsf.measures[i]
        rows.append(dict(extra, seed=int(s), label=clsf.labels[i], alternating=bool(clsf.alternating[i]),
                         one_sense=one_sense(m["ring_handedness"][:-1]) if extra["kind"] == "axisymmetric"
                         else False,
                         ring_handedness=m["ring_handedness"], ring_tangential=m["ring_tangential"],
                         end_shortening=float(short[i]), pinch_depth=float(pinch[i]),
                         pinch_depth_classify=m["pinch_depth_max"], end_spread=float(spread[i]),
                         end_rotation=float(rot[i]), status=status[i],
                         stable=None if res.stable is None else bool(res.stable.reshape(-1)[i]),
                         min_eigenvalue=None if res.min_eigenvalue is None else float(res.min_eigenvalue.reshape(-1)[i]),
                         grad_rms=float(res.grad_rms.reshape(-1)[i]), energy=float(res.energy.reshape(-1)[i]),
                         measures={k: m[k] for k in ("max_nonaffine_deflection_interior", "buckled_fraction_interior",
                                                     "tangential_fraction", "twist_mean", "twist_boundary",
                                                     "affine_squeeze_residual") if k in m}))
    return rows


def solve(scene, n, clamp, seeds, method, time_limit):
    ov, coef = per_length_overrides(scene, n, clamp)
    cfg = make_cfg(ov)
    model = cli.build_model(cfg)
    amp = float(cfg.solver.amplitude)
    t0 = time.perf_counter()
    if method == "batched":
        res = tb.minimize(model, model.initial_state(list(seeds), amplitude=amp), method="batched", gtol=1e-5,
                          max_iter=100000, time_limit=time_limit)
        qs, rs = res.q, [res]
    else:
        rs = [tb.minimize(model, model.initial_state(int(s), amplitude=amp), method=method, gtol=1e-5,
                          max_iter=100000, time_limit=time_limit) for s in seeds]
        qs = torch.stack([r.q for r in rs])
    wall = time.perf_counter() - t0
    with torch.no_grad():
        x = model.positions(qs)
    return model, cfg, coef, qs, x, rs, wall


def stack_results(rs):
    """One batch-like view of per-seed Results (status list, stacked tensors)."""
    if len(rs) == 1 and rs[0].converged.ndim:
        return rs[0]

    class R:
        pass

    r = R()
    r.status = [x.status for x in rs]
    r.stable = None if any(x.stable is None for x in rs) else torch.stack([torch.as_tensor(x.stable) for x in rs])
    r.min_eigenvalue = (None if any(x.min_eigenvalue is None for x in rs)
                        else torch.stack([torch.as_tensor(x.min_eigenvalue) for x in rs]))
    r.grad_rms = torch.stack([torch.as_tensor(x.grad_rms) for x in rs])
    r.energy = torch.stack([torch.as_tensor(x.energy) for x in rs])
    r.stages = [x.stages for x in rs]
    return r


def load_rows():
    return json.loads(RESULTS.read_text()) if RESULTS.exists() else []


def save_rows(rows):
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    tmp = RESULTS.with_suffix(".tmp")
    tmp.write_text("[\n" + ",\n".join(json.dumps(r) for r in rows) + "\n]\n")  # one row a line
    tmp.replace(RESULTS)


def key(r):
    return (r["scene"], r["n"], r["clamp"], r["seed"], r["method"])


def run(args):
    rows = load_rows()
    done = {key(r) for r in rows}
    STATES.mkdir(parents=True, exist_ok=True)
    for n in args.ns:
        for scene in args.scenes:
            seeds = [s for s in args.seeds if (scene, n, args.clamp, s, args.method) not in done]
            if not seeds:
                continue
            model, cfg, coef, qs, x, rs, wall = solve(scene, n, args.clamp, seeds, args.method, args.time_limit)
            res = stack_results(rs)
            clsf = tb.analysis.classify(model, qs)
            extra = dict(scene=scene, n=n, clamp=args.clamp, method=args.method, kind=coef["kind"],
                         wall_s=wall / len(seeds), coefficients=coef,
                         stages=str(rs[0].stages)[:200])
            new = measure_rows(model, x, clsf, res, seeds, extra)
            np.savez_compressed(STATES / f"{scene}_n{n}_{args.clamp}_{args.method}_s{'-'.join(map(str, seeds))}.npz",
                                q=qs.numpy(), x=x.numpy(), seeds=np.array(seeds))
            rows += new
            save_rows(rows)
            labs = collections.Counter(r["label"] for r in new)
            print(f"{scene} n={n} {args.clamp} {args.method}: {dict(labs)} status "
                  f"{dict(collections.Counter(r['status'] for r in new))} {wall:.1f} s "
                  f"({wall / len(seeds):.1f} s/seed)", flush=True)


def reclassify(args):
    """Relabel every saved state with the current classify (no solving)."""
    rows = load_rows()
    out = []
    for f in sorted(STATES.glob("*.npz")):
        d = np.load(f)
        stem = f.stem
        seeds = [int(s) for s in d["seeds"]]
        match = [r for r in rows if f"{r['scene']}_n{r['n']}_{r['clamp']}_{r['method']}_s" in stem
                 and stem.startswith(r["scene"]) and r["seed"] in seeds
                 and stem.endswith("_s" + "-".join(map(str, seeds)))]
        if not match:
            continue
        r0 = match[0]
        ov, _ = per_length_overrides(r0["scene"], r0["n"], r0["clamp"])
        model = cli.build_model(make_cfg(ov))
        x = torch.from_numpy(d["x"])
        clsf = tb.analysis.classify_positions(model.lattice, x)
        for i, s in enumerate(seeds):
            r = next(r for r in match if r["seed"] == s)
            m = clsf.measures[i]
            r.update(label=clsf.labels[i], alternating=bool(clsf.alternating[i]),
                     one_sense=one_sense(m["ring_handedness"][:-1]) if r["kind"] == "axisymmetric" else False,
                     ring_handedness=m["ring_handedness"], ring_tangential=m["ring_tangential"],
                     pinch_depth_classify=m["pinch_depth_max"])
            r["measures"] = {k: m[k] for k in ("max_nonaffine_deflection_interior", "buckled_fraction_interior",
                                               "tangential_fraction", "twist_mean", "twist_boundary",
                                               "affine_squeeze_residual") if k in m}
            out.append(r)
    keys = {key(r) for r in out}
    save_rows(out + [r for r in rows if key(r) not in keys])
    print(f"relabelled {len(out)} rows")


def table(args):
    rows = load_rows()
    groups = collections.defaultdict(list)
    for r in rows:
        if r["method"] == args.method and r["clamp"] == args.clamp:
            groups[(r["n"], r["clamp"], r["method"], r["scene"])].append(r)
    lines = ["| scene | n | thesis | shows | labels (6 seeds) | shortening | pinch | status |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for (n, clamp, method, scene), g in sorted(groups.items(), key=lambda kv: (kv[0][0], kv[0][1], kv[0][2],
                                                                                 ORDER.index(kv[0][3]))):
        g = sorted(g, key=lambda r: r["seed"])
        what, test = BEHAVIOUR[scene]
        if test is None:  # 6.12 against 6.11, seed by seed
            ref = {r["seed"]: r["end_spread"] for r in groups.get((n, clamp, method, "fig6_11_divergence"), [])}
            ok = [r["seed"] in ref and r["end_spread"] < ref[r["seed"]] for r in g]
        else:
            ok = [bool(test(r)) for r in g]
        labs = collections.Counter(r["label"] + ("*" if r["label"] == "torsional_buckling" and r["alternating"]
                                                 else "") for r in g)
        st = collections.Counter(r["status"] + ("" if r["stable"] in (True, None) else "/unstable") for r in g)
        sh = [r["end_shortening"] for r in g]
        pd = [r["pinch_depth"] for r in g]
        sp = f", spread {np.mean([r['end_spread'] for r in g]):.2f}" if "rotation" in scene or "divergence" in scene \
            or "stiff" in scene else ""
        lines.append(f"| {scene} | {n} {clamp} | {what} | **{sum(ok)}/{len(ok)}** | "
                     + ", ".join(f"{k} {v}" for k, v in labs.most_common())
                     + f" | {np.mean(sh):.4f} ({min(sh):.4f}–{max(sh):.4f}) | {np.mean(pd):.3f}{sp} | "
                     + ", ".join(f"{k} {v}" for k, v in st.items()) + " |")
    print("\n".join(lines))


def shows(g, groups, n, clamp, method, scene):
    """Per seed: whether the row shows the thesis's behaviour."""
    _, test = BEHAVIOUR[scene]
    if test is None:  # 6.12 against 6.11, seed by seed
        ref = {r["seed"]: r["end_spread"] for r in groups.get((n, clamp, method, "fig6_11_divergence"), [])}
        return [r["seed"] in ref and r["end_spread"] < ref[r["seed"]] for r in g]
    return [bool(test(r)) for r in g]


SHORT = {"breakthrough": "B", "torsional_buckling": "T", "internal_buckling": "I", "pinched": "P", "rotated": "R",
         "straight": "S"}


def compare(args):
    """One row a scene: the fraction of seeds showing the thesis's behaviour, the labels, the mean
    end shortening and pinch depth, for each (n, clamp) measured; and any solve not certified."""
    rows = [r for r in load_rows() if r["method"] == args.method]
    groups = collections.defaultdict(list)
    for r in rows:
        groups[(r["n"], r["clamp"], r["method"], r["scene"])].append(r)
    cols = sorted({(n, c) for (n, c, _, _) in groups}, key=lambda t: (t[1] != "joint", t[0]))
    head = "| scene | thesis | " + " | ".join(f"{c} n={n}: shows, labels, shortening / pinch" for n, c in cols) + " |"
    lines = [head, "| --- | --- | " + " | ".join("---" for _ in cols) + " |"]
    bad = []
    for scene in ORDER:
        cells = []
        for n, c in cols:
            g = sorted(groups.get((n, c, args.method, scene), []), key=lambda r: r["seed"])
            if not g:
                cells.append("")
                continue
            ok = shows(g, groups, n, c, args.method, scene)
            lab = collections.Counter(SHORT[r["label"]] + ("a" if r["label"] == "torsional_buckling" and r["alternating"]
                                                           else "1" if r["label"] == "torsional_buckling" and r["one_sense"]
                                                           else "") for r in g)
            extra = (f", spread {np.mean([r['end_spread'] for r in g]):.2f}"
                     if scene in ("fig6_11_divergence", "fig6_12_stiff_springs") else "")
            cells.append(f"**{sum(ok)}/{len(ok)}** " + " ".join(f"{v}{k}" for k, v in lab.most_common())
                         + f", {np.mean([r['end_shortening'] for r in g]):.4f} / {np.mean([r['pinch_depth'] for r in g]):.3f}"
                         + extra)
            bad += [f"{scene} n={n} {c} seed {r['seed']}: {r['status']}, stable {r['stable']}" for r in g
                    if r["status"] != "converged" or r["stable"] is not True]
        if any(cells):
            lines.append(f"| {scene} | {BEHAVIOUR[scene][0]} | " + " | ".join(cells) + " |")
    print("\n".join(lines))
    print(f"\nnot certified minima: {bad or 'none'}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--ns", type=int, nargs="+", default=[12])
    ap.add_argument("--seeds", type=int, nargs="+", default=list(range(6)))
    ap.add_argument("--scenes", nargs="+", default=SCENES, help="thesis scene names, or 'onset'")
    ap.add_argument("--clamp", choices=["joint", "penalty"], default="joint")
    ap.add_argument("--method", choices=["auto", "batched"], default="batched")
    ap.add_argument("--time-limit", type=float, default=None, help="per solve (auto) or per batch (batched), s")
    ap.add_argument("--reclassify", action="store_true")
    ap.add_argument("--table", action="store_true")
    ap.add_argument("--compare", action="store_true", help="one markdown row a scene over every (n, clamp)")
    ap.add_argument("--direct", action="store_true",
                    help="the command line's own (recalibrated, per-length) defaults, no conversion; rows in "
                         "results/remeasure_defaults.json")
    args = ap.parse_args()
    torch.set_num_threads(1)
    global DIRECT, RESULTS, STATES
    if args.direct:
        DIRECT, RESULTS, STATES = True, HERE / "results" / "remeasure_defaults.json", HERE / "results" / "remeasure_defaults"
    if args.scenes == ["onset"]:
        args.scenes = list(ONSET)
    if args.reclassify:
        reclassify(args)
    elif args.table:
        table(args)
    elif args.compare:
        compare(args)
    else:
        run(args)


if __name__ == "__main__":
    main()
