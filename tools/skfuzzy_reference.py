#!/usr/bin/env python3
"""Reference values of the Table 1 fuzzy gain scheduler, computed with scikit-fuzzy.

Reads a fuzzy system file of the rig (default deploy/fuzzy/table1.toml), builds the
same system with scikit-fuzzy's control API (its own membership functions, rule
evaluation and centroid), evaluates it on a set of inputs and writes a CSV that
controller/tests/skfuzzy_reference.rs asserts the Rust engine against.

    pip install scikit-fuzzy==0.5.0 numpy packaging scipy networkx
    python3 tools/skfuzzy_reference.py > controller/tests/data/skfuzzy_table1.csv
"""
import sys
import tomllib

import numpy as np
import skfuzzy as fuzz
from skfuzzy import control as ctrl

path = sys.argv[1] if len(sys.argv) > 1 else "deploy/fuzzy/table1.toml"
with open(path, "rb") as f:
    cfg = tomllib.load(f)


def membership(universe, set_cfg):
    if "triangle" in set_cfg:
        return fuzz.trimf(universe, set_cfg["triangle"])
    return fuzz.trapmf(universe, set_cfg["trapezoid"])


(inp,) = cfg["input"]  # Table 1 systems have one input, |s|
lo, hi = inp["universe"]
# Input universe fine enough that every corner point of the sets is a sample, so
# skfuzzy's interpolation of the input membership is exact.
in_universe = np.round(np.linspace(lo, hi, 4001), 12)
antecedent = ctrl.Antecedent(in_universe, inp["name"])
for s in inp["sets"]:
    antecedent[s["name"]] = membership(in_universe, s)

consequents = {}
for out in cfg["output"]:
    olo, ohi = out["universe"]
    universe = np.linspace(olo, ohi, out["samples"])
    c = ctrl.Consequent(universe, out["name"], defuzzify_method="centroid")
    for s in out["sets"]:
        c[s["name"]] = membership(universe, s)
    consequents[out["name"]] = c

rules = []
for r in cfg["rule"]:
    cond = None
    for var, term in r["if"]:
        t = antecedent[term]
        cond = t if cond is None else cond & t
    rules.append(ctrl.Rule(cond, tuple(consequents[v][t] for v, t in r["then"])))

sim = ctrl.ControlSystemSimulation(ctrl.ControlSystem(rules), clip_to_bounds=True)
inputs = [0.0, 0.001, 0.05, 0.1, 0.25, 0.333, 0.5, 0.75, 0.9, 1.0, 1.2, 1.5, 1.77, 2.0,
          2.345, 2.5, 2.9, 3.0, 3.25, 3.6, 3.99, 4.0, 4.5, 10.0]
names = [o["name"] for o in cfg["output"]]
print(",".join([inp["name"]] + names))
for x in inputs:
    sim.input[inp["name"]] = x
    sim.compute()
    print(",".join([repr(x)] + [repr(float(sim.output[n])) for n in names]))
