"""``testbed generate``: random scenarios that are valid, reproducible and a network problem."""

from __future__ import annotations

import math

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from testbed.cli import main
from testbed.model import generate, geometry, topology

CLASSES = st.builds(
    generate.Params,
    uavs=st.integers(1, 4), targets=st.integers(1, 8), relays=st.integers(0, 6),
    width=st.sampled_from([8, 12, 20, 30]), height=st.sampled_from([8, 12, 20, 30]),
    spacing=st.sampled_from([1, 2, 3]), moves=st.sampled_from([4, 8]), blocked=st.sampled_from([0.0, 0.1, 0.3]),
    faults=st.integers(0, 3), traffic=st.integers(0, 2), range=st.sampled_from([3.0, 5.0, 7.0]),
    starts=st.sampled_from(["home", "random"]), name_style=st.sampled_from(["plain", "unusual"]),
)


def _check(data: dict) -> None:
    topo = topology.parse(data, "<generated>")  # valid: what `testbed validate` runs
    rng2 = topo.radio.range ** 2
    backbone = [topo.home.pos, *(r.pos for r in topo.relays)]
    # the backbone grows from home: every relay in range of home or of an earlier relay
    for i, r in enumerate(topo.relays):
        assert any(geometry.dist2(r.pos, b) <= rng2 for b in backbone[: i + 1]), r
    # every target beyond the range of home and every relay
    for t in topo.targets:
        assert all(geometry.dist2(t.pos, b) > rng2 for b in backbone), t
    # blocked cells cut nobody off: home reaches every target and every start on the lattice
    nbrs = geometry.neighbours(topo.map)
    seen, todo = {topo.home.pos}, [topo.home.pos]
    while todo:
        for q in nbrs[todo.pop()]:
            if q not in seen:
                seen.add(q)
                todo.append(q)
    assert set(topo.target_positions.values()) <= seen and set(topo.uav_starts.values()) <= seen
    assert topo.clock.max_steps >= 20


@settings(max_examples=300, deadline=None)
@given(params=CLASSES, seed=st.integers(0, 2**32 - 1))
def test_every_generated_scenario_is_valid_and_a_network_problem(params, seed):
    try:
        data = generate.scenario(params, seed, "gen")
    except generate.Unsuitable:
        return  # the caller redraws; what it writes is checked below
    _check(data)
    assert generate.scenario(params, seed, "gen") == data  # reproducible from its seed


def test_a_thousand_files_of_many_classes_all_validate(tmp_path):
    classes = [
        generate.Params(uavs=u, targets=t, relays=r, moves=m, blocked=b, faults=f, starts=s, name_style=n)
        for u, t, r, m, b, f, s, n in [
            (2, 3, 2, 4, 0.0, 0, "home", "plain"), (3, 5, 4, 8, 0.1, 1, "random", "unusual"),
            (4, 8, 5, 4, 0.2, 2, "home", "plain"), (2, 4, 0, 8, 0.0, 0, "random", "plain"),
        ]
    ]
    total = 0
    for i, params in enumerate(classes):
        scenarios, _ = generate.generate(params, 250, seed=i)
        names = [s["name"] for s in scenarios]
        assert len(set(names)) == len(names)
        for data in scenarios:
            _check(data)
            total += 1
    assert total == 1000


def test_the_command_writes_files_that_validate_and_the_same_seed_the_same_files(tmp_path, capsys):
    args = ["generate", "--count", "4", "--seed", "11", "--uavs", "3", "--targets", "5", "--relays", "4",
            "--map", "24x20", "--blocked", "0.1", "--faults", "2", "--traffic", "1", "--moves", "8"]
    assert main([*args, "--out", str(tmp_path / "a")]) == 0
    assert main([*args, "--out", str(tmp_path / "b")]) == 0
    a, b = sorted((tmp_path / "a").glob("*.yaml")), sorted((tmp_path / "b").glob("*.yaml"))
    assert len(a) == 4 and [p.name for p in a] == [p.name for p in b]
    assert all(x.read_text() == y.read_text() for x, y in zip(a, b))
    assert all(p.name.startswith("g11-") and "u3t5r4-24x20" in p.name for p in a)
    assert main(["validate", *map(str, a)]) == 0
    data = yaml.safe_load(a[0].read_text())
    assert len(data["uavs"]) == 3 and len(data["targets"]) == 5 and data["map"]["moves"] == 8
    assert main([*args, "--out", str(tmp_path / "a")]) == 2  # never over existing files


@pytest.mark.parametrize("bad, message", [
    (["--map", "20"], "expected WIDTHxHEIGHT"),
    (["--blocked", "0.7"], "a share of the waypoints"),
    (["--count", "0"], "expected a whole number >= 1"),
    (["--relays", "400", "--map", "4x4"], "no suitable scenario"),
])
def test_bad_options_are_one_line_errors(tmp_path, capsys, bad, message):
    try:
        code = main(["generate", "--count", "1", "--seed", "1", "--out", str(tmp_path), *bad])
    except SystemExit as exit_:  # a usage error, from argparse
        code = exit_.code
    err = capsys.readouterr().err.strip()
    assert code == 2 and message in err and len(err.splitlines()) == 1, err


def test_targets_are_within_reach_of_the_backbone():
    p = generate.Params(relays=2, range=5.0, reach=2.0, width=40, height=40)
    scenarios, _ = generate.generate(p, 50, seed=3)
    for data in scenarios:
        topo = topology.parse(data)
        backbone = [topo.home.pos, *(r.pos for r in topo.relays)]
        for t in topo.targets:
            cheb = min(max(abs(t.pos[0] - b[0]), abs(t.pos[1] - b[1])) for b in backbone)
            assert cheb <= math.ceil(2.0 * 5.0 / p.spacing) * p.spacing
