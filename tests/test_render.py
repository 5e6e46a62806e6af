"""Every flow renders only the commands its scene needs."""
from __future__ import annotations

import re

import pytest

from granflow.config.sweep import expand
from granflow.lammps.render import render
from granflow.rheology import CHUTE_MEAN_OVER_SURFACE

from conftest import tiny_config


def _inputs(**cg):
    cfg = tiny_config()
    if cg:
        cfg["coarse_grain"] = cg
    return {c.study: render(c) for c in expand(cfg)}


def _has(text: str, pattern: str) -> bool:
    return re.search(pattern, text, re.M) is not None


@pytest.fixture(scope="module")
def inputs():
    return _inputs()


def test_common_commands(inputs):
    for name, text in inputs.items():
        assert _has(text, r"^pair_style\s+gran/hooke/history "), name
        assert _has(text, r"^fix\s+integrate flow nve/sphere"), name
        assert _has(text, r"^thermo_modify\s+lost error"), name
        assert _has(text, r"^fix\s+halt_overlap all halt"), name
        assert _has(text, r"^dump\s+particles all custom .* c_sa\[6\] i_frozen"), name
        assert _has(text, r"^dump\s+particles all custom \d+ particles\.bin "), name
        assert _has(text, r"^dump_modify\s+particles sort id time yes$"), name  # binary: no format
        assert "{{" not in text and "{%" not in text, name


def test_gravity_only_where_needed(inputs):
    assert not _has(inputs["couette"], r"^fix\s+\S+ \S+ gravity")
    assert _has(inputs["gravity_shear"], r"^fix\s+gravity flow gravity 9.81 vector 0 0 -1")
    assert _has(inputs["bidisperse"], r"^fix\s+gravity flow gravity 9.81 vector 0 0 -1")
    assert _has(inputs["chute"], r"^fix\s+gravity flow gravity 9.81 chute 25")


def test_plate_only_in_plate_flows(inputs):
    for name in ("couette", "gravity_shear", "bidisperse"):
        assert _has(inputs[name], r"^fix\s+plate_load top aveforce NULL NULL v_plate_fz"), name
        assert _has(inputs[name], r"^fix\s+plate_xy top setforce 0.0 0.0 NULL"), name
        assert _has(inputs[name], r"^velocity\s+top set 0.2 0.0 0.0"), name
    assert not _has(inputs["chute"], r"aveforce|^fix\s+plate|^create_atoms\s+4|^group\s+top")


def test_species_only_in_bidisperse(inputs):
    assert _has(inputs["bidisperse"], r"^set\s+group flow type/fraction 2 0.5 ")
    assert _has(inputs["bidisperse"], r"^set\s+type 2 diameter 0.0015")
    for name in ("couette", "gravity_shear", "chute"):
        assert not _has(inputs[name], r"type/fraction|^set\s+type 2 "), name


def test_contact_dump_only_for_contact_stress(inputs):
    for text in inputs.values():
        assert not _has(text, r"^dump\s+contacts")
        assert not _has(text, r"pair/local fx fy fz p1 p2 p3")
    for name, text in _inputs(stress="contact").items():
        assert _has(text, r"^dump\s+contacts all local \d+ contacts.dump index "), name
        assert _has(text, r"^compute\s+contact_force all pair/local fx fy fz p1 p2 p3"), name


def test_no_rank_layout_for_one_rank(inputs):
    assert not _has(inputs["couette"], r"^processors")
    cfg = tiny_config(ranks=2)
    text = render(expand(cfg)[0])
    assert _has(text, r"^processors\s+\* \* 1")


def test_template_files_follow_inheritance():
    from granflow.lammps.render import template_files

    names = {f: [p.name for p in template_files(f)]
             for f in ("couette", "gravity_shear", "chute", "bidisperse_shear")}
    assert names["chute"] == ["base.lmp.j2", "chute.lmp.j2"]
    assert set(names["bidisperse_shear"]) == {"base.lmp.j2", "_plate.lmp.j2",
                                              "gravity_shear.lmp.j2", "bidisperse_shear.lmp.j2"}


def test_dump_holds_only_what_the_stress_method_reads(inputs):
    """No forces (nothing reads them); stress/atom only for the virial method; the overlap
    monitor on every OVERLAP_EVERY_ROWS-th thermo row, outside thermo_style."""
    from granflow.lammps.render import OVERLAP_EVERY_ROWS

    for name, text in inputs.items():
        dump = re.search(r"^dump\s+particles all custom .*$", text, re.M).group(0)
        assert dump.split()[6:] == ("id type x y z vx vy vz diameter mass c_sa[1] c_sa[2] c_sa[3] "
                                    "c_sa[4] c_sa[5] c_sa[6] i_frozen").split(), name
        assert _has(text, r"^compute\s+sa all stress/atom NULL virial"), name
        thermo = int(re.search(r"^thermo\s+(\d+)", text, re.M).group(1))
        every = int(re.search(r"^fix\s+overlap_rows all ave/time (\d+) 1 (\d+) ", text, re.M).group(1))
        assert every == OVERLAP_EVERY_ROWS * thermo, name
        assert _has(text, rf"^fix\s+halt_overlap all halt {every} v_overlap_row > 0.05 "), name
        assert _has(text, rf"^fix\s+overlap_print all print {every} \"GRANFLOW-OVERLAP "), name
        assert not _has(text, r"^thermo_style.*overlap"), name
    for name, text in _inputs(stress="contact").items():
        dump = re.search(r"^dump\s+particles all custom .*$", text, re.M).group(0)
        assert dump.split()[6:] == "id type x y z vx vy vz diameter mass i_frozen".split(), name
        assert not _has(text, r"^compute\s+\S+ all stress/atom"), name


def test_chute_starts_at_the_measured_speed():
    """The chute's starting surface speed: from mu(I) = tan theta on CHUTE_START, whose fit
    must give back the steady mean speeds it was fitted to (rheology.py's table, U /
    CHUTE_MEAN_OVER_SURFACE = v_surface, h_d 20, d 1 mm) within 2 %; a case's `v_start`
    replaces it in the input."""
    from granflow.config.sweep import bagnold_guess
    for theta, U in ((22, 0.221), (23, 0.329), (24, 0.455), (25, 0.621)):
        g = bagnold_guess({"theta": theta, "h_d": 20, "d": 1e-3, "g": 9.81})
        assert g["source"] == "CHUTE_START"
        assert g["v_surface"] * CHUTE_MEAN_OVER_SURFACE == pytest.approx(U, rel=0.02), theta
    cfg = tiny_config()
    cfg["studies"] = [s for s in cfg["studies"] if s["flow"] == "chute"]
    default = render(expand(cfg)[0])
    cfg["studies"][0].setdefault("base", {})["v_start"] = 0.4321
    text = render(expand(cfg)[0])
    assert _has(text, r"^variable\s+v_bagnold atom 0\.4321\*\(1\.0-")
    assert "v_surface from v_start" in text and "v_surface from CHUTE_START" in default
    assert not _has(default, r"^variable\s+v_bagnold atom 0\.4321\*")
