"""``fallrisk validate --calibration SCENES... --field F [--truth DIR | --trials N]``: the engine's p_fall
binned against the simulated fall frequency over a set of scenes, with the Brier score and its decomposition
(formulas: ``fitting.metrics``), a reliability diagram PNG and a JSON.

The simulated frequency is the stored oracle truth when ``--truth`` is given (a folder of truth files named
like the scene files, e.g. ``oracle_dev/truth`` for ``oracle_dev/scenes``; ``auto``: each scene's
``../truth/<its file name>``, so scene sets from several folders mix; or one truth file for one scene), else
the validator's Monte Carlo (``validate.sim.simulate``, ``--trials`` per scene).
"""

from __future__ import annotations

from pathlib import Path

from fallrisk_jax.errors import InputError
from fallrisk_jax.report.atomic import write_json_atomic


def scene_inputs(args: list[str]) -> list[Path]:
    """Each argument: an input file, or a folder of scene JSONs (``*.json``, or those in its ``scenes/``)."""
    out: list[Path] = []
    for a in args:
        p = Path(a)
        if not p.exists():
            raise InputError(f"{p}: no such file or folder; give scene files or a folder of scene JSONs")
        if p.is_dir() and not (p / "depth.png").exists():  # an RGB-D folder is one input
            files = sorted(p.glob("*.json")) or sorted((p / "scenes").glob("*.json"))
            if not files:
                raise InputError(f"{p}: a folder without scene JSONs (*.json, or scenes/*.json); "
                                 f"give the scene files or their folder")
            out += files
        else:
            out.append(p)
    return out


def truth_file(truth: str, scene: Path, n_scenes: int) -> Path:
    """The truth file of ``scene``: ``DIR/<scene file name>``, the one file given, or with ``auto`` the
    oracle's layout ``<scene folder>/../truth/<scene file name>``."""
    if truth == "auto":
        f = scene.parent.parent / "truth" / scene.name
        if not f.is_file():
            raise InputError(f"--truth auto: no truth file {f} for {scene} (the oracle's layout: scenes/ and "
                             f"truth/ side by side); give the truth folder with --truth DIR")
        return f
    t = Path(truth)
    if t.is_dir():
        f = t / scene.name
        if not f.is_file():
            raise InputError(f"--truth {t}: no truth file {scene.name} for {scene}; give the folder holding "
                             f"one truth file per scene, named like the scene files")
        return f
    if n_scenes > 1:
        raise InputError(f"--truth {t}: one truth file for {n_scenes} scenes; give the folder of the truth "
                         f"files (named like the scene files)")
    return t


def calibration_main(a, v, field: str, extra: dict) -> int:
    from fallrisk_jax.commands.output import print_warnings
    from fallrisk_jax.commands.validate import _model_p, _truth
    from fallrisk_jax.fitting import metrics
    from fallrisk_jax.inputs import read_input

    if a.bins < 1:
        raise InputError(f"--bins must be >= 1, got {a.bins}")
    scenes = scene_inputs(a.scene)
    # everything that can be refused is refused before any scoring or simulation
    loaded = []
    for s in scenes:
        spec, _, _, warns = read_input(s, v.cfg)
        print_warnings(s, warns)
        truth = None
        if a.truth:
            tf = truth_file(a.truth, s, len(scenes))
            truth = _truth(str(tf), field)
            missing = [o.name for o in spec.objects if o.name not in truth]
            if missing:
                raise InputError(f"--truth {tf} has no object {missing[0]!r} of {s}; a truth file fits the "
                                 f"scene JSON it was simulated from: give that scene, or drop --truth to "
                                 f"simulate")
            bad = [n for n in (o.name for o in spec.objects) if not _is_p(truth[n])]
            if bad:
                raise InputError(f"--truth {tf}: object {bad[0]!r} of field {field!r} has no p_fall in "
                                 f"[0, 1]; give the oracle's truth file")
        loaded.append((s, spec, truth))
    from fallrisk_jax.scene.device import common_shapes, needed_shapes

    shapes = common_shapes([needed_shapes(spec, v.cfg) for _, spec, _ in loaded])
    rows = []
    for s, spec, truth in loaded:
        model_p = _model_p(spec, v, shapes)
        if truth is not None:
            target = {o.name: (float(truth[o.name]["p_fall"]), None) for o in spec.objects}
        else:
            from fallrisk_jax.validate.sim import simulate

            res = simulate(spec, field, a.trials, a.seed, workers=a.workers, progress=not a.no_progress,
                           **extra)
            target = {n: (r[0], a.trials) for n, r in res.items()}
        for o in spec.objects:
            p, n = target[o.name]
            rows.append({"scene": spec.name, "file": s.name, "object": o.name, "p_model": model_p[o.name],
                         "p_sim": p, "trials": n})
    table = metrics.reliability_table([r["p_model"] for r in rows], [r["p_sim"] for r in rows], a.bins,
                                      a.binning)
    source = f"stored truth ({a.truth})" if a.truth else f"validator, {a.trials} trials per scene"
    _print(table, field, len(loaded), len(rows), source)
    if a.out:
        out = Path(a.out)
        out.mkdir(parents=True, exist_ok=True)
        doc = {"field": field, "source": source, "scenes": [s.name for s, _, _ in loaded], "objects": rows,
               **table}
        write_json_atomic(out / f"calibration_{field}.json", doc)
        from fallrisk_jax.report.figures import reliability_diagram

        reliability_diagram(table, out / f"reliability_{field}.png",
                            title=f"{field}: engine vs {'stored truth' if a.truth else 'validator'}, "
                                  f"{len(rows)} objects in {len(loaded)} scenes")
        print(f"wrote {out}/calibration_{field}.json, reliability_{field}.png")
    return 0


def _is_p(t) -> bool:
    p = t.get("p_fall") if isinstance(t, dict) else None
    return isinstance(p, int | float) and not isinstance(p, bool) and 0.0 <= p <= 1.0


def _print(table: dict, field: str, n_scenes: int, n_objects: int, source: str) -> None:
    print(f"calibration  field={field}  {n_objects} objects in {n_scenes} scenes  simulated P: {source}")
    print(f"{table['binning']} bins: engine p_fall against the simulated fall frequency (Wilson 95 %)")
    print(f"{'bin':>13} {'count':>6} {'mean pred':>9} {'observed':>8} {'ci95':>15}")
    for b in table["bins"]:
        if b["count"] == 0:
            print(f"[{b['lo']:.3f},{b['hi']:.3f}] {0:>6} {'-':>9} {'-':>8}")
            continue
        lo, hi = b["observed_ci"]
        print(f"[{b['lo']:.3f},{b['hi']:.3f}] {b['count']:>6} {b['mean_pred']:>9.3f} {b['observed']:>8.3f} "
              f"[{lo:6.3f},{hi:6.3f}]")
    print(f"Brier {table['brier']:.4f} = reliability {table['reliability']:.4f} - resolution "
          f"{table['resolution']:.4f} + uncertainty {table['uncertainty']:.4f} + within-bin "
          f"{table['within_bin_variance']:.4f} - {table['within_bin_covariance']:.4f}; against single trials "
          f"(0/1) {table['brier_trials']:.4f}")
