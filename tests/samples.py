"""Sample data the tests share: contacts and void points on a bore, a model explored from them,
and a results record."""

import numpy as np

from metrology.config import GpisSection
from metrology.gpis import ERGPIS
from metrology.results import FeatureResult, RunResults, part_verdict


def bore_data(n, rng, noise=0.0, radius=20.0):
    """Probe-centre contacts on a cylinder (a Ø60 bore, r = 10 tip) and void points inside it."""
    th, z = rng.uniform(0, 2 * np.pi, n), rng.uniform(-18, -2, n)
    contacts = np.c_[radius * np.cos(th), radius * np.sin(th), z] + rng.normal(0, noise, (n, 3)) * (
        noise > 0
    )
    rv, tv, zv = (
        (radius - 2) * np.sqrt(rng.uniform(0, 1, 2 * n)),
        rng.uniform(0, 2 * np.pi, 2 * n),
        rng.uniform(-18, -2, 2 * n),
    )
    return contacts, np.c_[rv * np.cos(tv), rv * np.sin(tv), zv]


def labelled(rng, n=300):
    """E-GPIS training data on the bore: contacts labelled 0, void points 1."""
    contacts, void = bore_data(n, rng, noise=0.05)
    return np.r_[contacts, void], np.r_[np.zeros(len(contacts)), np.ones(len(void))]


def explore(contacts, void, normals=None, cfg=None, batch=40):
    """An ER-GPIS model fed the contacts (and their force normals, when given) in batches, with
    the void points spread over the same updates, as an exploration would."""
    er = ERGPIS(cfg or GpisSection(device="cpu"), np.random.default_rng(0))
    per = max(1, len(void) // max(1, len(contacts) // batch))
    for i, k in zip(range(0, len(contacts), batch), range(0, len(void), per), strict=False):
        n = None if normals is None else normals[i : i + batch]
        er.update(contacts[i : i + batch], void[k : k + per], n)
    return er


def results(run_id="demo/1", verdict="fail"):
    """A results record with a passing diameter and a failing roundness."""
    features = [
        FeatureResult(
            "bore",
            "diameter",
            "cylinder",
            "lsq",
            "mm",
            60.0,
            60.05,
            0.05,
            0.2,
            0.2,
            0.03,
            "pass",
            n_points=2580,
            element={"centre_mm": [0.0, 0.0, -10.0], "axis": [0.0, 0.0, 1.0], "radius_mm": 30.025},
        ),
        FeatureResult(
            "round",
            "roundness",
            "circle",
            "lsq",
            "mm",
            0.0,
            0.2,
            0.2,
            0.1,
            None,
            0.02,
            "fail",
            "900 points; noise floor 0.0300 mm",
            0.05,
        ),
    ]
    return RunResults(
        run_id=run_id,
        job_name="demo",
        part_name="OBJ.1",
        part_serial="SN-1",
        operator="me",
        seed=7,
        started_utc="2026-12-13T20:00:00+00:00",
        status="complete",
        verdict=part_verdict(features),
        features=features,
        metrics={"cd_mm2": 1.5},
        software_version="0.1.0",
        software_commit="0123abc",
        job_sha256="ab" * 32,
        drawing_number="DRW-100",
        drawing_revision="C",
        cell="sim",
    )
