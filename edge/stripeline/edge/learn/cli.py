"""`stripeline train`: fit the part classifier on recordings or rendered parts, export ONNX, report held-out scores."""

from __future__ import annotations

import argparse
import sys
from importlib.metadata import entry_points
from pathlib import Path

import numpy as np

from stripeline.proto.argtypes import finite_float, int_range

from ..files import writable_file
from ..parts.classes import UNKNOWN
from ..parts.recipe import Recipe
from .dataset import TrainingError, check_labels, write_report
from .onnx_classifier import OnnxClassifier
from .training import class_borders, fit, format_report, load_cache, save_cache

# Entry-point group of the sources of rendered training parts: `--synthetic` takes the one named
# "synthetic" (the simulators declare it; the edge never imports them).
TRAINING_PARTS = "stripeline.training_parts"


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "train", help="train the ONNX part classifier",
        description="Train the learned part classifier (logistic regression on measurements and shape features, "
                    "with a per-class envelope for unknown parts) and export it to ONNX. The report gives "
                    "held-out accuracy and confusion matrices for the model and for the recipe's rules.")
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument("--recordings", nargs="+", type=Path, metavar="DIR",
                        help="scan recordings labelled by DIR/labels.csv (id,class) or the renderer's truth.json")
    source.add_argument("--synthetic", type=int_range(1, 100_000), metavar="N",
                        help="render N parts of the default classes (cylinders and boxes) and train on those")
    p.add_argument("--out", type=Path, required=True, metavar="MODEL.onnx", help="where to write the model")
    p.add_argument("--recipe", type=Path, help="recipe giving the classes and segmentation (default: the shipped one)")
    p.add_argument("--seed", type=int_range(0, 2**32 - 1), default=0, help="seed of the rendered parts and of the held-out split")
    p.add_argument("--held-out", type=finite_float(0, 1, lo_open=True, hi_open=True), default=0.25, metavar="FRACTION",
                   help="share of the parts kept out of training to score the model (default 0.25)")
    p.add_argument("--report", type=Path, metavar="FILE.json", help="also write the report as JSON")
    p.add_argument("--parts-cache", type=Path, metavar="FILE.npz",
                   help="keep the reconstructed parts' features here and reuse them when the same data is asked "
                        "for again (rendering is the slow step)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.add_argument("--json", action="store_true", help="print the report as JSON on standard output")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    recipe = Recipe.load(args.recipe) if args.recipe else Recipe.default()
    classes = [c.name for c in recipe.classes]
    if not 0 < args.held_out < 1:
        raise TrainingError(f"--held-out must lie between 0 and 1, got {args.held_out}")
    if args.out.suffix != ".onnx":
        raise TrainingError(f"--out {args.out}: name the model file *.onnx (the recipe's classifier key points at it)")
    # Files to write and folders to read, checked before minutes of rendering and fitting, not after.
    writable_file(args.out, TrainingError, "model file (--out)")
    for option, path in (("--report", args.report), ("--parts-cache", args.parts_cache)):
        if path is not None:
            writable_file(path, TrainingError, f"{option} file")
    for folder in args.recordings or ():
        if not folder.is_dir():
            raise TrainingError(f"--recordings {folder}: {'is a file, not' if folder.exists() else 'there is no'} "
                                f"a recording folder (one made by `stripeline record`)")
    if args.synthetic is not None:
        source = training_parts("synthetic")
        rendered = list(source.CLASSES)
        if args.synthetic < 6 * len(rendered):
            raise TrainingError(f"--synthetic {args.synthetic}: render at least {6 * len(rendered)} parts "
                                f"so every class has some to train on and some held out")
        if classes != rendered:
            raise TrainingError(f"--synthetic renders the default classes {rendered}, but the recipe has "
                                f"{classes}; train on labelled --recordings for other classes")
        data = {"synthetic": args.synthetic, **source.SETTINGS}
        key = {"seed": args.seed, "recipe": recipe.name, **data}
        parts = load_cache(args.parts_cache, key)
        if parts is None:
            parts = source.rendered_parts(args.synthetic, args.seed, recipe, progress=not args.quiet)
    else:
        from .dataset import recording_parts

        data = {"recordings": [str(d.resolve()) for d in args.recordings]}
        key = {"recipe": recipe.name, **data}
        parts = load_cache(args.parts_cache, key)
        if parts is None:
            parts = [p for d in args.recordings for p in recording_parts(d, recipe, progress=not args.quiet)]
    if args.parts_cache:
        save_cache(args.parts_cache, key, parts)
    check_labels("training parts", [p.label for p in parts], classes)
    command = "stripeline train " + (f"--synthetic {args.synthetic}" if args.synthetic is not None else
                                     "--recordings " + " ".join(str(d) for d in args.recordings))
    provenance = {"command": f"{command} --seed {args.seed} --held-out {args.held_out}", "seed": args.seed,
                  "held_out": args.held_out,
                  "parts": len(parts), "recipe": recipe.name, **data}
    try:
        model, report = fit(parts, classes, seed=args.seed, held_out=args.held_out, provenance=provenance,
                            borders=class_borders(recipe))
    except ValueError as exc:
        raise TrainingError(str(exc)) from None
    from . import export  # onnx is slow to import: only when a model is written

    export.save(model, args.out)
    # The file as the station will run it: onnxruntime must agree with the NumPy reference.
    runner = OnnxClassifier(args.out)
    x = np.stack([p.features for p in parts])
    said = [p.class_name for p in runner.predict(x)]
    expected = [classes[c] if c >= 0 else UNKNOWN for c in model.predicted_classes(x)]
    disagree = sum(a != b for a, b in zip(said, expected))
    report["onnx_disagreements"] = disagree
    report["model_id"] = runner.model_id
    if getattr(args, "json", False):
        import json

        print(json.dumps(report, default=str))
    else:
        print(format_report(report))
    print(f"wrote {args.out} ({args.out.stat().st_size} bytes, model id {runner.model_id}); "
          f"onnxruntime and NumPy disagree on {disagree} of {len(parts)} parts",
          file=sys.stderr if getattr(args, "json", False) else sys.stdout)
    if disagree:
        print(f"train: warning: onnxruntime and NumPy differ on {disagree} part(s), at the probability or "
              f"envelope threshold (float32 against float64)", file=sys.stderr)
    if args.report:
        write_report(args.report, report)
    return 0


def training_parts(name: str):
    """The training-parts source `name` of the entry-point group TRAINING_PARTS.

    A source has CLASSES (the class names it renders, in the recipe's order), SETTINGS (a JSON-able dict of
    what fixes its parts besides their number and the seed: part of the parts cache's key and of the
    model's provenance) and rendered_parts(n_parts, seed, recipe, progress) -> list[LabelledPart].
    """
    found = entry_points(group=TRAINING_PARTS, name=name)
    if not found:
        raise TrainingError(f"--{name} renders parts: install the simulators (pip install ./sim)")
    return next(iter(found)).load()
