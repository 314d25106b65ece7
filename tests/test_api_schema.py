"""Property-based pass over the OpenAPI schema (schemathesis): no request gets a 5xx.

The endpoints that run for long by design (the event stream, batch simulations) are tested
in test_api.py instead."""

import pytest

schemathesis = pytest.importorskip("schemathesis")
from hypothesis import HealthCheck, settings  # noqa: E402

from shev_dash.api import create_app  # noqa: E402
from shev_dash.realtime import RealtimeRunner  # noqa: E402
from shev_dash.store import RunStore  # noqa: E402


def make_app(tmp_dir):
    store = RunStore(tmp_dir)
    return create_app(RealtimeRunner(store=store), store)


import tempfile  # noqa: E402

APP = make_app(tempfile.mkdtemp(prefix="shev-schema-"))
schema = schemathesis.openapi.from_asgi("/openapi.json", APP).exclude(path_regex="^/api/(stream|batch)$")


@schema.parametrize()
@settings(max_examples=25, deadline=None, suppress_health_check=list(HealthCheck))
def test_no_server_errors(case):
    response = case.call()
    assert response.status_code < 500, (case.method, case.path, case.body, response.text[:500])
