"""A Dask preload for the processes of the private cluster (see `cluster`): each ends when
the process that started it is gone, and their HTTP servers answer only those the rig's own
servers would answer.

Dask calls `dask_setup(server)` in the scheduler, each nanny and each worker once it is
listening."""

from __future__ import annotations

import json
import os
import signal
import threading
import time

from shev_dash.studies.cluster import GUARD_DASHBOARD_ENV, GUARD_GRACE_S, GUARD_POLL_S


def dask_setup(server) -> None:
    from distributed import Scheduler
    watch_parent(os.getppid())
    app = getattr(server, "http_application", None)
    if app is not None:  # only the scheduler's may serve the dashboard
        DashboardGate.install(app, os.environ.get(GUARD_DASHBOARD_ENV) if isinstance(server, Scheduler) else None)


def watch_parent(parent_pid: int) -> None:
    """Close this process (as Ctrl-C would: `dask spec` closes its server on SIGTERM) when its
    parent dies, and exit outright if closing takes longer than GUARD_GRACE_S."""
    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(GUARD_POLL_S)
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(GUARD_GRACE_S)
        os._exit(1)

    threading.Thread(target=watch, name="shev-cluster-guard", daemon=True).start()


class DashboardGate:
    """A tornado rule in front of every route of the scheduler's HTTP server (the dashboard's
    pages, its bokeh websockets, Dask's JSON and proxy routes): a request passes only with a
    loopback Host, no foreign Origin and one of the session's tokens (`?token=`, Bearer, or
    the rig's cookie, which the browser sends here too: cookies are per host, not per port).
    Every answer carries the secure headers but the content policy (bokeh's pages are inline
    scripts), and one that came with `?token=` leaves the cookie for the page's own requests.
    Without settings (the dashboard was not asked for) every request is refused."""

    @staticmethod
    def install(app, settings: str | None) -> None:
        from tornado.routing import Matcher, Rule
        from tornado.web import OutputTransform, RequestHandler

        from shev_dash.server.security import SECURITY_HEADERS, AccessPolicy
        config = json.loads(settings) if settings else None
        policy = AccessPolicy(*config["tokens"][:1], view_token=(config["tokens"][1:] or [None])[0]) if config else None
        if policy is not None:
            policy.cookie_name = config["cookie"]

        def given(request) -> str | None:
            return policy.given_token(request.headers, request.query)

        def refusal(request) -> tuple[int, str] | None:
            if policy is None:
                return 404, "the Dask dashboard is off (start shev-dash serve with --dask-dashboard)\n"
            refused = policy.refusal(request.headers.get("Host"), request.headers.get("Origin"))
            if refused is not None:
                return refused[0], refused[2] + "\n"
            if not policy.may_watch(given(request)):
                return 401, "open the Dask dashboard from the link on shev-dash's studies page (it carries the token)\n"
            return None

        class Refused(Matcher):
            def match(self, request):
                answer = refusal(request)
                return None if answer is None else {"target_kwargs": {"answer": answer}}

        class Refuse(RequestHandler):
            def initialize(self, answer):
                self.answer = answer

            def prepare(self):
                self.set_status(self.answer[0])
                self.set_header("Content-Type", "text/plain; charset=utf-8")
                self.finish(self.answer[1])

        class Headers(OutputTransform):
            def __init__(self, request):
                token = given(request) if policy is not None and "token=" in request.query else None
                self.cookie = policy.set_cookie_header(token) if token and policy.may_watch(token) else None

            def transform_first_chunk(self, status_code, headers, chunk, finishing):
                for name, value in SECURITY_HEADERS.items():
                    headers[name] = "frame-ancestors 'none'" if name == "Content-Security-Policy" else value
                if self.cookie:
                    headers.add("Set-Cookie", self.cookie)
                return status_code, headers, chunk

        app.default_router.rules.insert(0, Rule(Refused(), Refuse))
        for application in (app, *getattr(app, "applications", ())):  # the dashboard's bokeh pages are one of its own
            application.transforms.append(Headers)
