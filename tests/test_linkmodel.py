"""Property tests of the link model (pure)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from testbed.model.links import LinkParams, in_contact, link_graph, link_loss

unit = st.floats(min_value=0.0, max_value=1.0, allow_nan=False)
ranges = st.floats(min_value=0.5, max_value=1000.0, allow_nan=False)
params_st = st.builds(LinkParams, range=ranges, loss=unit, loss_edge=unit)
coord = st.integers(min_value=-50, max_value=50)
pos_st = st.tuples(coord, coord)


@st.composite
def scenes(draw):
    n = draw(st.integers(min_value=1, max_value=8))
    names = [f"n{i}" for i in range(n)]
    positions = {name: draw(pos_st) for name in names}
    up = {name: draw(st.booleans()) for name in names}
    params = draw(st.builds(LinkParams, range=st.floats(min_value=0.5, max_value=60.0), loss=unit, loss_edge=unit))
    return positions, up, params


def test_loss_shape():
    p = LinkParams(range=10.0, loss=0.1, loss_edge=0.4)
    assert link_loss(0.0, p) == pytest.approx(0.1)
    assert link_loss(5.0, p) == pytest.approx(0.1)
    assert link_loss(7.5, p) == pytest.approx(0.3)
    assert link_loss(10.0, p) == pytest.approx(0.5)
    assert link_loss(10.0001, p) is None
    assert link_loss(10.0, LinkParams(range=10.0, loss=0.8, loss_edge=0.8)) == 1.0


def test_params_validated_and_from_spec():
    with pytest.raises(ValueError):
        LinkParams(range=0.0)
    with pytest.raises(ValueError):
        LinkParams(range=1.0, loss=1.5)
    from testbed.model.topology import RadioSpec

    p = LinkParams.from_spec(RadioSpec(range=7.0, loss=0.1, loss_edge=0.2))
    assert p == LinkParams(7.0, 0.1, 0.2)


@given(params_st, st.floats(min_value=0, max_value=2000), st.floats(min_value=0, max_value=2000))
def test_monotone_in_distance(params, d1, d2):
    lo, hi = sorted((d1, d2))
    l_lo, l_hi = link_loss(lo, params), link_loss(hi, params)
    if l_hi is not None:
        assert l_lo is not None and l_lo <= l_hi + 1e-12
    if l_lo is None:
        assert l_hi is None
    for value in (l_lo, l_hi):
        assert value is None or params.loss - 1e-12 <= value <= 1.0


@given(params_st, st.floats(min_value=0, max_value=2000))
def test_in_range_iff_within(params, d):
    assert (link_loss(d, params) is not None) == (d <= params.range)


@settings(max_examples=200)
@given(scenes())
def test_graph_properties(scene):
    positions, up, params = scene
    g = link_graph(positions, up, params)
    assert set(g.nodes) == set(positions)
    for a in positions:
        for b in positions:
            if a == b:
                continue
            d = math.dist(positions[a], positions[b])
            linked = g.has_edge(a, b)
            # symmetry (undirected graph, but check attributes via both orders too)
            assert linked == g.has_edge(b, a)
            # a down radio has no links; in range iff dist <= range
            d2 = (positions[a][0] - positions[b][0]) ** 2 + (positions[a][1] - positions[b][1]) ** 2
            expected = up[a] and up[b] and d2 <= params.range * params.range
            assert linked == expected
            if linked:
                e = g.edges[a, b]
                assert e["dist"] == pytest.approx(d)
                assert e["loss"] == pytest.approx(link_loss(min(d, params.range), params))
    for n in positions:
        if not up[n]:
            assert g.degree(n) == 0


def test_in_contact_chain():
    p = LinkParams(range=2.0)
    positions = {"a": (0, 0), "b": (2, 0), "c": (4, 0), "d": (9, 9)}
    g = link_graph(positions, {}, p)
    assert in_contact(g, "a", "c") and in_contact(g, "c", "a")
    assert not in_contact(g, "a", "d")
    assert not in_contact(g, "a", "zz")
    g2 = link_graph(positions, {"b": False}, p)
    assert not in_contact(g2, "a", "c")
