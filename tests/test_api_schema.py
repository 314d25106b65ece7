"""Property-based pass over the OpenAPI schema (schemathesis): no request gets a 5xx.

The requests carry the session token, so the fuzzer reaches past the access check. Batch jobs
are accepted but never started here (no workers): the API's answers are what is under test,
and test_api.py runs real jobs. The event stream runs for as long as asked, by design."""

import pytest
from helpers import need

pytestmark = pytest.mark.slow  # servers, browsers, clusters or long runs: not in the quick subset

schemathesis = need("schemathesis")
from hypothesis import HealthCheck, settings  # noqa: E402

from shev_dash.service.rig import Rig

from shev_dash.server.api import create_app  # noqa: E402
from shev_dash.studies.batch_jobs import BatchJobs  # noqa: E402
from shev_dash.io.library import CycleLibrary  # noqa: E402
from shev_dash.live.realtime import RealtimeRunner  # noqa: E402
from shev_dash.access import AccessPolicy  # noqa: E402
from shev_dash.io.store import RunStore  # noqa: E402

TOKEN = "schema-test-token"


def make_app(tmp_dir):
    store = RunStore(tmp_dir)
    library = CycleLibrary(store.root / "cycles")
    rig = Rig(RealtimeRunner(store=store, cycles=library), store, library=library, jobs=BatchJobs(store, workers=0))
    return create_app(rig, AccessPolicy(TOKEN))


import tempfile  # noqa: E402

APP = make_app(tempfile.mkdtemp(prefix="shev-schema-"))
schema = schemathesis.openapi.from_asgi("/openapi.json", APP, headers={"Host": "127.0.0.1", "Authorization": f"Bearer {TOKEN}"})
schema = schema.exclude(path_regex="^/api/stream$")


@schema.parametrize()
@settings(max_examples=15, deadline=None, suppress_health_check=list(HealthCheck))
def test_no_server_errors(case):
    response = case.call(headers={"Authorization": f"Bearer {TOKEN}", "Host": "127.0.0.1"})
    assert response.status_code < 500, (case.method, case.path, case.body, response.text[:500])
