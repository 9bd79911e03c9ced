"""The schemas of a station's set-up files (recipe, calibration, rig): keys and types, checked with jsonschema.

Each schema refuses unknown keys and values of the wrong type, naming the file, the line and the key (the
line is found in the file's text). Ranges and physics (a plane through the camera, min above max) stay with
the code that reads each file: these say what the file may hold, those whether it makes sense.
"""

from __future__ import annotations

import difflib
import json
import re

import jsonschema

# ---- building blocks: every leaf says in words what it must be ("description"), for the message ----------

NUMBER = {"type": "number", "description": "a number (without quotes)"}
TEXT = {"type": "string", "description": "text in quotes"}
OBJECT = {"type": "object", "description": "a table / JSON object"}
WHOLE = {"type": "integer", "description": "a whole number (without quotes)"}


def numbers(n: int | None = None, lo: int | None = None, hi: int | None = None, what: str = "numbers") -> dict:
    lo, hi = (n, n) if n is not None else (lo, hi)
    count = f"{lo}" if lo == hi else f"{lo}..{hi}"
    return {"type": "array", "items": NUMBER, "minItems": lo, "maxItems": hi,
            "description": f"a list of {count} {what} (without quotes)"}


def table(properties: dict, *, required=(), what: str = "a table", unknown: str | None = None,
          missing: str | None = None) -> dict:
    """`unknown` / `missing`: the message for a key not named here / a required one not given, with {key},
    {table} (the table's dotted path) and {n} (a [[table]]'s number, from 1) filled in."""
    out = {"type": "object", "properties": properties, "required": list(required), "additionalProperties": False,
           "description": what}
    if unknown:
        out["x-unknown"] = unknown
    if missing:
        out["x-missing"] = missing
    return out


def choice(*values: str) -> dict:
    return {"enum": list(values), "description": "one of " + ", ".join(f'"{v}"' for v in values)}


def null_or(schema: dict) -> dict:
    return {"anyOf": [{"type": "null"}, schema], "description": schema["description"] + " (or null)"}


# ---- the files ---------------------------------------------------------------------------------------------

MEASUREMENTS = ("max_height_mm", "mean_height_mm", "top_range_mm", "slope_deg", "volume_mm3", "footprint_mm2")
BOUND = {**table({"min": NUMBER, "max": NUMBER}, what="a bound { min = .., max = .. } (either or both)"),
         "minProperties": 1}
BOUNDS = table({m: BOUND for m in MEASUREMENTS}, what="a table of { min, max } bounds on measurements",
               unknown="unknown measurement '{key}' in {table}")

RECIPE = table({
    "name": TEXT,
    "classifier": {**TEXT, "description": 'text in quotes: "rules" or a path to an .onnx model'},
    "segmentation": table({k: NUMBER for k in ("threshold_mm", "edge_mm", "min_area_mm2", "gap_mm", "padding_mm")},
                          what="a [segmentation] table", unknown="[segmentation] has no setting '{key}'"),
    "class": {"type": "array", "minItems": 1, "description": "one or more [[class]] tables",
              "items": table({"name": TEXT, "limits": BOUNDS, **{m: BOUND for m in MEASUREMENTS}},
                             required=("name",), what="a [[class]] table with a name",
                             unknown="unknown measurement '{key}' in [[class]] #{n}",
                             missing='class #{n} needs a name = "..."')},
    "limits": BOUNDS,
    "heads": table({"class_head": choice("laser", "colour", "both"), "max_height_tol_mm": NUMBER,
                    "volume_tol_pct": NUMBER, "top_range_tol_mm": NUMBER}, what="a [heads] table"),
}, what="a recipe")

PLANE = table({"normal": numbers(3), "d": NUMBER}, required=("normal", "d"), what='a plane {"normal": [3], "d": ..}')
CALIBRATION = table({
    "image_size": {**numbers(2, what="whole numbers [width, height]"), "items": WHOLE},
    "camera_matrix": {"type": "array", "items": numbers(3), "minItems": 3, "maxItems": 3,
                      "description": "a 3x3 matrix: a list of 3 lists of 3 numbers"},
    "dist_coeffs": numbers(lo=4, hi=5, what="numbers [k1, k2, p1, p2, k3]"),
    "distortion_model": choice("brown", "division"),
    "division_kappa": NUMBER,
    "laser_plane": null_or(PLANE),
    "belt_plane": null_or(PLANE),
    "motion_per_count": null_or(numbers(3)),
    "quality": OBJECT,            # the calibration procedure's figures, as it wrote them
    "colour_head": OBJECT,        # the colour head's rig-to-belt section: colour/rig.py checks it
    "station": TEXT, "note": TEXT, "created": TEXT,    # who and when, kept and written back
}, what="a calibration")

SENSOR = table({"h_pixels": WHOLE, "v_pixels": WHOLE, "width_mm": NUMBER, "height_mm": NUMBER},
               required=("h_pixels", "v_pixels", "width_mm", "height_mm"), what="a sensor table")
DEVICE = table({**{k: NUMBER for k in ("x", "y", "z", "psi", "phi", "theta", "k1", "k2", "f")}, "sensor": SENSOR},
               what="a device (x, y, z, psi, phi, theta, k1, k2, f and sensor)")
RIG = table({"format": TEXT, "units": TEXT, "projector": DEVICE, "cam1": DEVICE, "cam2": DEVICE, "report": OBJECT},
            what="a one-shot rig")

SCHEMAS = {"recipe": RECIPE, "calibration": CALIBRATION, "rig": RIG}


def check(data, kind: str | dict, *, where: str, text: str | None, error: type[Exception], fmt: str,
          hint: str = "") -> None:
    """Raise `error` naming `where`:line and the key if `data` (parsed from `text`, a `fmt` "toml" or "json"
    file) does not fit schema `kind` (a name in SCHEMAS or a schema). The first problem in file order."""
    schema = SCHEMAS[kind] if isinstance(kind, str) else kind
    problems = _leaves(jsonschema.Draft202012Validator(schema).iter_errors(data))
    if not problems:
        return
    lines = text.splitlines() if text else []
    # the first in file order; a key missing last (a misspelt key is also "missing": its own name says more)
    found = [(p.validator == "required", _line(lines, list(p.absolute_path) + _unknown_key(p), fmt) or 1 << 30,
              _problem(p)) for p in problems]
    _, line, message = min(found)
    line = None if line == 1 << 30 else line
    tail = f" ({hint})" if hint else ""
    raise error(f"{where}:{line}: {message}{tail}" if line else f"{where}: {message}{tail}")


def _leaves(problems) -> list:
    """A null-or-X value that is neither: X's own problems (they name the key inside it)."""
    out = []
    for p in problems:
        if p.validator == "anyOf" and p.instance is not None and p.context:
            inner = [c for c in p.context if c.schema_path and c.schema_path[0] == 1]
            out += _leaves(inner) if inner else [p]
        else:
            out.append(p)
    return out


def _dotted(path) -> str:
    out = ""
    for part in path:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


def _unknown_key(problem) -> list:
    if problem.validator == "additionalProperties" and isinstance(problem.instance, dict):
        known = problem.schema.get("properties", {})
        return [next(k for k in problem.instance if k not in known)]
    return []


def _problem(p) -> str:
    path = list(p.absolute_path)
    if p.validator == "additionalProperties" and isinstance(p.instance, dict):
        known = list(p.schema.get("properties", {}))
        key = _unknown_key(p)[0]
        near = difflib.get_close_matches(key, known, n=1, cutoff=0.6)
        where = f" in {_dotted(path)}" if path else ""
        said = _say(p.schema.get("x-unknown"), path, key) or f"unknown key '{_dotted(path + [key])}'"
        return said + (f" (did you mean '{near[0]}'?)" if near else "") + f"; known{where}: {', '.join(known)}"
    if p.validator == "required":
        missing = next(k for k in p.validator_value if k not in p.instance)
        return (_say(p.schema.get("x-missing"), path, missing)
                or f"'{_dotted(path + [missing])}' is missing ({p.schema.get('description', 'required')})")
    tail = ""
    while path and isinstance(path[-1], int):     # an item of a list: the list's key, then its index
        tail = f"[{path.pop()}]" + tail
    name = f"'{_dotted(path)}'{tail}" if path else "the file"
    described = p.schema.get("description")
    if described is None:                      # a keyword of an array's item schema, e.g. minItems
        described = p.message
    return f"{name} must be {described}, got {_shown(p.instance)}"


def _say(template: str | None, path: list, key: str) -> str | None:
    if template is None:
        return None
    n = next((i + 1 for i in reversed(path) if isinstance(i, int)), 0)
    return template.format(key=key, table=_dotted(path) or "the file", n=n)


def _shown(value) -> str:
    text = json.dumps(value) if not isinstance(value, float) else repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _line(lines: list[str], path: list, fmt: str) -> int | None:
    if not lines or not path:
        return None
    return _json_line(lines, path) if fmt == "json" else _toml_line(lines, path)


def _json_line(lines: list[str], path: list) -> int | None:
    """The line of the deepest key of `path` found in order (an index keeps its parent's line)."""
    text = "\n".join(lines)
    at, line = 0, None
    for part in path:
        if isinstance(part, int):
            continue
        m = re.compile(r'"' + re.escape(str(part)) + r'"\s*:').search(text, at)
        if m is None:
            break
        at = m.end()
        line = text.count("\n", 0, m.start()) + 1
    return line


_HEADER = re.compile(r'^\s*(\[\[?)\s*([^\]]+?)\s*\]\]?')
_KEY = re.compile(r'^\s*("[^"]*"|[A-Za-z0-9_-]+(?:\s*\.\s*(?:"[^"]*"|[A-Za-z0-9_-]+))*)\s*=')


def _keys(text: str) -> list:
    return [k.strip().strip('"') for k in re.split(r"\.(?=(?:[^\"]*\"[^\"]*\")*[^\"]*$)", text)]


def _toml_line(lines: list[str], path: list) -> int | None:
    """The line whose table header and key make the longest prefix of `path` (arrays of tables counted)."""
    table: list = []
    seen: dict[tuple, int] = {}          # array-of-tables path -> how many so far
    best, best_len = None, 0
    for n, line in enumerate(lines, 1):
        h = _HEADER.match(line)
        if h:
            names = _keys(h.group(2))
            if h.group(1) == "[[":
                key = tuple(names)
                seen[key] = seen.get(key, -1) + 1
                table = [*names, seen[key]]
            else:
                table = names
                # a [class.limits] under the latest [[class]]: the index of that class
                if names and tuple(names[:1]) in seen:
                    table = [names[0], seen[tuple(names[:1])], *names[1:]]
            here = table
        else:
            k = _KEY.match(line)
            if not k:
                continue
            here = [*table, *_keys(k.group(1))]
        common = 0
        for a, b in zip(here, path):
            if a != b:
                break
            common += 1
        if common == len(here) and common > best_len:
            best, best_len = n, common
    return best
