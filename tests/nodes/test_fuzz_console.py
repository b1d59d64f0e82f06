"""Property-based fuzz of the operator console's requests, over real HTTP (issue 13: console requests).

Hypothesis draws JSON bodies for ``/api/model`` and ``/api/drive`` with
every value at its extremes (term specs unknown, over-long, with parameters
at nan/1e-300/1e300; positions at ±1e300, strings, lists, booleans) and
Host/Origin/token headers from a set of allowed and foreign ones, against a
console bound beyond loopback (token and allow-list on). After every
request: the answer is one of the statuses the console uses (never a 500 or
a dropped connection); nothing from a foreign Host, a foreign Origin or
without the token is ever accepted; the page's target stays inside the
operator's reach; every model change the console queued is one the master's
loop can apply and publish (its terms parse and encode as a ``model``
message).
"""

from __future__ import annotations

import http.client
import json

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from common import terms as T
from common import wire
from tests.helpers import hostile_wire
from tests.helpers.faults import measured

pytestmark = pytest.mark.network

N_REQUESTS = 500

hostile_json = st.recursive(
    st.none() | st.booleans() | st.integers(-2**70, 2**70) | hostile_wire.any_float | st.sampled_from(
        hostile_wire._ODD_STRINGS + ("coulomb(v_s=nan)", "stribeck(v_s=1e-300)", "coulomb(v_s=0." + "0" * 70 + "1)",
                                     "mass", "coulomb")),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.sampled_from(["add", "terms", "replaces", "x_m",
                                                                                  "active", "x"]), inner, max_size=3),
    max_leaves=8)
spec = hostile_wire.term_spec() | hostile_wire.long_spec
model_body = st.fixed_dictionaries({"add": spec | hostile_json},
                                   optional={"replaces": hostile_json}) | st.fixed_dictionaries(
    {"terms": st.lists(spec, max_size=6) | hostile_json}) | st.builds(lambda x: {"terms": ["mass", "damping", x]}, spec)
drive_body = st.fixed_dictionaries({}, optional={"x_m": hostile_json, "active": hostile_json})


class _Master:
    pass


def _build():
    from common.app import build
    from common.app import scenario as scenario_mod
    from master.console import Console, DrivenOperator

    sc = scenario_mod.load("quick", {})
    master, sim_op = build.master_from(sc)
    op = DrivenOperator(sim_op)
    con = Console(0, bind="0.0.0.0", allow_hosts=["teleop.lab"], master=master, operator=op, guard_env={},
                  info={"robot": "t", "terms_available": T.available_terms()}).start()
    return con, op


def test_hostile_console_requests_get_a_clean_answer_and_queue_only_what_the_loop_can_apply():
    con, op = _build()
    P, tok = con.port, con.guard.token
    good_host = f"teleop.lab:{P}"
    statuses: dict[int, int] = {}
    try:
        @settings(max_examples=N_REQUESTS, database=None, deadline=None, suppress_health_check=list(HealthCheck))
        @given(path=st.sampled_from(["/api/model", "/api/drive", "/api/nope"]), model=model_body, drive=drive_body,
               host=st.sampled_from([good_host] * 4 + [f"evil.example:{P}", f"127.0.0.1:{P}", "teleop.lab", ""]),
               origin=st.sampled_from([None, f"http://{good_host}"] * 2 + [f"http://evil.example:{P}", "null"]),
               token=st.sampled_from([tok] * 4 + [None, tok[:-1] + "A", ""]),
               raw=st.one_of(st.none(), st.none(), st.none(), st.none(), st.binary(max_size=64), st.just(b"{" * 3000)))
        def one(path, model, drive, host, origin, token, raw):
            body = raw if raw is not None else json.dumps(model if path == "/api/model" else drive).encode()
            h = {"Host": host, "Content-Type": "application/json"}
            if origin is not None:
                h["Origin"] = origin
            if token is not None:
                h["X-Teleop-Token"] = token
            c = http.client.HTTPConnection("127.0.0.1", P, timeout=10)
            c.request("POST", path, body=body, headers=h)
            r = c.getresponse()
            r.read()
            c.close()
            statuses[r.status] = statuses.get(r.status, 0) + 1
            assert r.status in (200, 400, 401, 403, 404, 409, 413, 415, 421), r.status
            foreign = host != good_host or token != tok or origin not in (None, f"http://{good_host}")
            if foreign:
                assert r.status != 200, (host, origin, token)
            assert op.min_m <= op.target_m <= op.max_m
            # what the console queued for the loop: terms that parse and that the loop can publish
            current = ["mass", "damping", "stiffness"]
            while con._requests:
                req = con._requests.popleft()
                terms = req[1] if req[0] == "set" else __import__("master.console", fromlist=["next_terms"]).next_terms(
                    current, req[1], req[2])
                T.Model(terms)
                wire.encode("model", seq=0, t=0.0, model_id=1, terms=terms)
        one()
    finally:
        con.close()
    measured("console-fuzz", requests=sum(statuses.values()), statuses=statuses)
    assert statuses.get(200, 0) > 0 and statuses.get(421, 0) > 0 and statuses.get(401, 0) > 0, statuses
