"""Rebuilding the shipped default model from seeded data: collect → train → train the proximity and free-space nets → train the
paper's baselines → collect the policy's rollouts → calibrate (one command)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Callable

from .data.collect import collect
from .ood.baselines import NETS, BaselineConfig, load_baselines
from .ood.baselines.checkpoint import file_name
from .ood.model_folder import ASSETS
from .ood.policy import OODAwarePolicy
from .ood.proximity import ProximityConfig
from .output_files import write_atomic
from .policy.config import PolicyConfig, TrainConfig
from .policy.train import save_checkpoint, train
from .training.baselines import BaselineTraining, demonstration_frames, save_baseline, train_baseline
from .training.calibrate import calibrate, record_tree_parameters
from .training.calibration_config import CalibrationConfig
from .training.proximity import proximity_frames, save_proximity, train_proximity
from .training.ranges import RANGE_CAP, free_space_frames

TUNED_PARAMETERS = {name: {"n_consecutive": n} for name, n in (
    ("proximity", 4), ("patch", 6), ("mahalanobis", 6), ("vib_kl", 4), ("flow", 4), ("rnd", 6), ("ae", 4),
    ("vae_r", 4), ("vae_kl", 4))}
TUNED_ON = ("n_consecutive in 3, 4, 6, tree infer, dev seeds 0-9 of nf1_sensor_failure, nf2_dead_end, "
            "nf2_local_minimum, nf3_dynamic_obstacle with and without their failures; score = handled - runs with a "
            "false detection, ties to 4 then the larger (infer-bt tune-detection)")

RECIPE = {
    "train": {"episodes": 150, "seed": 0, "steps": 300},
    "calibration": {"episodes": 60, "seed": 0, "steps": 300},
    # the trained policy's own nominal rollouts of the calibration worlds: the change channel's band is fitted on them
    "rollouts": {"episodes": 60, "seed": 0, "steps": 300},
    "model": PolicyConfig().to_dict(),
    "training": {"epochs": 8, "seed": 0, "threads": 1},  # results are deterministic for a fixed thread count
    "proximity": {"episodes": 200, "seed": 0, "epochs": 16, "threads": 2, "head": "conv3", "downsample": 1},
    # the free-space net the tree's guard reads (`infer-bt train-ranges`)
    "ranges": {"episodes": 200, "seed": 0, "epochs": 16, "threads": 2},
    # the paper's external baselines (`infer-bt train-baseline all`), on the policy's demonstrations
    "baselines": {"epochs": 8, "every": 3, "seed": 0, "threads": 1},
    "calibrate": CalibrationConfig(detector="proximity").to_dict(),  # the calibrate command's defaults otherwise
    # each detector's own n_consecutive, for runs that swap it in (`--detector`): `infer-bt tune-detection` on a
    # dev-seed sweep (docs/results.md, "Each detector's own tree parameters"); written into band.json
    "tree_parameters": {"values": TUNED_PARAMETERS, "tuned_on": TUNED_ON},
}


def build_default(work: str | Path, out: str | Path = ASSETS / "default", log: Callable[[str], None] = print) -> Path:
    """Run the whole recipe in ``work`` (resumable) and copy ``policy.pt``, ``proximity.pt``, ``ranges.pt``,
    ``patch.npz``, the baseline nets and ``band.json`` to ``out``."""
    work, out = Path(work), Path(out)
    log(f"collect train ({RECIPE['train']['episodes']} episodes) → {work / 'train'}")
    collect(work / "train", RECIPE["train"]["episodes"], RECIPE["train"]["seed"], split="train", steps=RECIPE["train"]["steps"])
    log(f"collect calibration ({RECIPE['calibration']['episodes']} episodes) → {work / 'calibration'}")
    collect(work / "calibration", RECIPE["calibration"]["episodes"], RECIPE["calibration"]["seed"], split="calibration",
            steps=RECIPE["calibration"]["steps"])
    cfg = PolicyConfig.from_dict(RECIPE["model"])
    tcfg = TrainConfig(epochs=RECIPE["training"]["epochs"], threads=RECIPE["training"]["threads"])
    log(f"train {cfg.arch} (beta {cfg.beta}, {tcfg.epochs} epochs)")
    model, metrics = train(work / "train", cfg, tcfg, seed=RECIPE["training"]["seed"],
                           on_step=lambda m: log(f"  epoch {m['epoch']}: bc {m['bc']:.4f} kl {m['kl']:.1f} "
                                                 f"val |w| {m.get('val_omega_mae', float('nan')):.3f}") if "epoch_done" in m else None)
    save_checkpoint(work / "model" / "policy.pt", model, work / "train", tcfg, RECIPE["training"]["seed"], metrics)
    px = RECIPE["proximity"]
    log(f"proximity net ({px['episodes']} worlds with placed objects, {px['epochs']} epochs)")
    images, labels = proximity_frames(px["episodes"], px["seed"])
    pcfg = ProximityConfig(head=px["head"], downsample=px["downsample"])
    net, pmetrics = train_proximity(images, labels, pcfg, epochs=px["epochs"], seed=px["seed"], threads=px["threads"],
                                    on_epoch=lambda m: log(f"  epoch {m['epoch']}: val mse {m['val_mse']:.4f}"))
    save_proximity(work / "model" / "proximity.pt", net, pmetrics, {**px, "frames": len(images)})
    rg = RECIPE["ranges"]
    log(f"free-space net ({rg['episodes']} worlds, off-centre and turned poses, {rg['epochs']} epochs)")
    images, labels = free_space_frames(rg["episodes"], rg["seed"])
    rnet, rmetrics = train_proximity(images, labels, ProximityConfig(cap=RANGE_CAP), epochs=rg["epochs"],
                                     seed=rg["seed"], threads=rg["threads"],
                                     on_epoch=lambda m: log(f"  epoch {m['epoch']}: val mse {m['val_mse']:.4f}"))
    save_proximity(work / "model" / "ranges.pt", rnet, rmetrics, {**rg, "frames": len(images)})
    bl = RECIPE["baselines"]
    bcfg = BaselineTraining(epochs=bl["epochs"], seed=bl["seed"], every=bl["every"], threads=bl["threads"])
    frames = demonstration_frames(work / "train", bcfg.every, (cfg.v_scale, cfg.omega_scale), bcfg.val_fraction)
    for net_name in NETS:
        log(f"baseline {net_name} ({bcfg.epochs} epochs)")
        bnet, bmetrics = train_baseline(frames, BaselineConfig(net_name, image=tuple(cfg.image)), bcfg,
                                        on_epoch=lambda m: log(f"  epoch {m['epoch']}: val loss {m['val_loss']:.5f}"))
        save_baseline(work / "model" / file_name(net_name), bnet, bmetrics, work / "train", bcfg)
    log("provisional calibration (the paper's KL alone), so the policy can drive its rollouts")
    calibrate(model, work / "calibration", CalibrationConfig(detector="vib_kl", detectors=("vib_kl",))).write(work / "model")
    ro = RECIPE["rollouts"]
    log(f"collect rollouts of the policy ({ro['episodes']} episodes) → {work / 'rollouts'}")
    collect(work / "rollouts", ro["episodes"], ro["seed"], split="calibration", steps=ro["steps"],
            policy=OODAwarePolicy.load(work / "model"), driver=f"policy:{work / 'model'}")
    log("calibrate")
    result = calibrate(model, work / "calibration", CalibrationConfig.from_dict(RECIPE["calibrate"]), proximity=net,
                       baselines=load_baselines(work / "model"), change_data=work / "rollouts")
    result.write(work / "model")
    record_tree_parameters(work / "model", RECIPE["tree_parameters"]["values"], RECIPE["tree_parameters"]["tuned_on"])
    out.mkdir(parents=True, exist_ok=True)
    files = ["policy.pt", "proximity.pt", "ranges.pt", "patch.npz", *(file_name(n) for n in NETS), "band.json"]
    for f in files:  # band.json last: it names the others
        shutil.copyfile(work / "model" / f, out / f)
    write_atomic(out / "RECIPE.json", json.dumps(RECIPE, indent=2))
    log(f"wrote {out}")
    return out


PAPER_RECIPE = {
    # the paper's configuration of the same policy: its VIB weight beta = 1e-6 (the authors deploy it; the default's
    # 1e-4 is this project's choice), on the default's own data and training
    "train": RECIPE["train"],
    "calibration": RECIPE["calibration"],
    "model": PolicyConfig(beta=1e-6).to_dict(),
    "training": RECIPE["training"],
    # the paper's KL (band), the authors' deployed rule, and the appearance detectors, on this policy's encoder
    "calibrate": CalibrationConfig(detector="vib_kl", detectors=("vib_kl", "vib_kl_authors", "patch",
                                                                  "mahalanobis")).to_dict(),
}


def build_paper(work: str | Path, out: str | Path, default: str | Path = ASSETS / "default",
                log: Callable[[str], None] = print) -> Path:
    """The paper-configuration policy (beta 1e-6, `PAPER_RECIPE`): the default's datasets (collected in ``work``,
    or found there) → train → calibrate; ``ranges.pt`` (the tree's guard reads the cameras only) is the default
    model's. Not shipped (the package's models fill the asset budget): this rebuilds it into ``out``."""
    work, out = Path(work), Path(out)
    r = PAPER_RECIPE
    for split in ("train", "calibration"):
        log(f"collect {split} ({r[split]['episodes']} episodes) → {work / split}")
        collect(work / split, r[split]["episodes"], r[split]["seed"], split=split, steps=r[split]["steps"])
    cfg = PolicyConfig.from_dict(r["model"])
    tcfg = TrainConfig(epochs=r["training"]["epochs"], threads=r["training"]["threads"])
    log(f"train {cfg.arch} (beta {cfg.beta:g}, {tcfg.epochs} epochs)")
    model, metrics = train(work / "train", cfg, tcfg, seed=r["training"]["seed"],
                           on_step=lambda m: log(f"  epoch {m['epoch']}: bc {m['bc']:.4f} kl {m['kl']:.1f}")
                           if "epoch_done" in m else None)
    save_checkpoint(work / "paper" / "policy.pt", model, work / "train", tcfg, r["training"]["seed"], metrics)
    log("calibrate")
    calibrate(model, work / "calibration", CalibrationConfig.from_dict(r["calibrate"])).write(work / "paper")
    out.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(Path(default) / "ranges.pt", out / "ranges.pt")
    for f in ("policy.pt", "patch.npz", "band.json"):  # band.json last
        shutil.copyfile(work / "paper" / f, out / f)
    write_atomic(out / "RECIPE.json", json.dumps(r, indent=2))
    log(f"wrote {out}")
    return out


GNM_RECIPE = {
    # the default's kinds of world, each with its goal chain (views every 2 m on the centreline); every corridor
    # turns a corner, since a view paired with a goal round a bend is what the gnm must learn (and its band cover)
    "train": {"episodes": 150, "seed": 0, "steps": 300, "goals_every_m": 2.0, "corridor_turns": 1},
    "calibration": {"episodes": 60, "seed": 0, "steps": 300, "goals_every_m": 2.0, "corridor_turns": 1},
    "model": PolicyConfig(arch="gnm", channels=(16, 32, 32, 32)).to_dict(),
    "training": {"epochs": 10, "seed": 0, "threads": 2},
    # the posterior's Mahalanobis distance with the change channel (the default: the KL alone misses a pedestrian
    # stepping in, docs/results.md) and the paper's KL, as published (no change channel)
    "calibrate": CalibrationConfig(detector="mahalanobis", detectors=("vib_kl", "mahalanobis")).to_dict(),
}


def build_gnm(work: str | Path, out: str | Path = ASSETS / "gnm", default: str | Path = ASSETS / "default",
              log: Callable[[str], None] = print) -> Path:
    """The shipped goal-conditioned model (``policy: gnm``): collect demonstrations with goal chains → train the gnm
    → calibrate its detectors and goal check; ``ranges.pt`` (the free-space net the tree's guard reads, which reads
    the cameras only) is the default model's. Resumable in ``work``."""
    from .policy.train_gnm import train_gnm

    work, out = Path(work), Path(out)
    r = GNM_RECIPE
    for split in ("train", "calibration"):
        log(f"collect {split} with goal chains ({r[split]['episodes']} episodes) → {work / split}")
        collect(work / split, r[split]["episodes"], r[split]["seed"], split=split, steps=r[split]["steps"],
                goals_every_m=r[split]["goals_every_m"], corridor_turns=r[split].get("corridor_turns"))
    cfg = PolicyConfig.from_dict(r["model"])
    tcfg = TrainConfig(epochs=r["training"]["epochs"], threads=r["training"]["threads"])
    log(f"train gnm (beta {cfg.beta}, {tcfg.epochs} epochs)")
    model, metrics = train_gnm(work / "train", cfg, tcfg, seed=r["training"]["seed"],
                               on_step=lambda m: log(f"  epoch {m['epoch']}: bc {m['bc']:.4f} distance {m['distance']:.4f} "
                                                     f"val distance {m.get('val_distance_mae_m', float('nan')):.2f} m")
                               if "epoch_done" in m else None)
    save_checkpoint(work / "model" / "policy.pt", model, work / "train", tcfg, r["training"]["seed"], metrics)
    log("calibrate")
    calibrate(model, work / "calibration", CalibrationConfig.from_dict(r["calibrate"])).write(work / "model")
    out.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(Path(default) / "ranges.pt", out / "ranges.pt")
    for f in ("policy.pt", "band.json"):  # band.json last
        shutil.copyfile(work / "model" / f, out / f)
    write_atomic(out / "RECIPE.json", json.dumps(r, indent=2))
    log(f"wrote {out}")
    return out
