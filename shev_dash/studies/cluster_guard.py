"""A Dask preload for the processes of the private cluster (see `cluster`): each refuses to
work in a folder that is not private, ends when the process that started it is gone, and
their HTTP servers answer only those the rig's own servers would answer.

Dask calls `dask_setup(server)` in the scheduler, each nanny and each worker once it is
listening."""

from __future__ import annotations

import json
import os
import signal

from shev_dash.lifetime import watch_parent
from shev_dash.studies.cluster import GUARD_DASHBOARD_ENV, GUARD_GRACE_S, GUARD_POLL_S, SCRATCH_ENV, check_private_directory


def dask_setup(server) -> None:
    from distributed import Scheduler
    refuse_shared_workspace(server)
    # closed as Ctrl-C would close it (`dask spec` closes its server on SIGTERM), else ended
    watch_parent(lambda: os.kill(os.getpid(), signal.SIGTERM), grace_s=GUARD_GRACE_S, poll_s=GUARD_POLL_S)
    app = getattr(server, "http_application", None)
    if app is not None:  # only the scheduler's may serve the dashboard
        DashboardGate.install(app, os.environ.get(GUARD_DASHBOARD_ENV) if isinstance(server, Scheduler) else None)


def refuse_shared_workspace(server) -> None:
    """Exit at once unless the private folder the cluster was given is private and holds this
    process's workspace (Dask would fall back to a shared one it could not use)."""
    import sys
    from pathlib import Path
    from sim_core.errors import InputError
    given = os.environ.get(SCRATCH_ENV)
    try:
        if not given:
            raise InputError("scratch", "no private folder was given to the cluster's process")
        folder = check_private_directory(given).resolve()
        workspace = Path(server.local_directory).resolve()
        if folder not in workspace.parents:
            raise InputError("scratch", f"the workspace {workspace} is outside the private folder {folder}")
    except InputError as exc:
        print(f"shev-dash cluster: refused to start: {exc}", file=sys.stderr, flush=True)
        os._exit(3)


class DashboardGate:
    """A tornado rule in front of every route of the scheduler's HTTP server (the dashboard's
    pages, its bokeh websockets, Dask's JSON routes): a request passes only with a loopback
    Host, no foreign Origin and one of the session's tokens (`?token=` or Bearer), or the
    dashboard's own pass. bokeh's pages make requests of their own that carry no token, so the
    answer to a page opened with `?token=` leaves that pass as a cookie: a random value made
    here, in the scheduler, for this dashboard alone and never a session token (a browser
    sends a cookie to every port of the host, OWASP's reason to keep a credential out of
    one). Dask's proxy routes (which reach other ports of the machine) are refused. Every
    answer carries the secure headers but the content policy (bokeh's pages are inline
    scripts). Without settings (the dashboard was not asked for) every request is refused."""

    PASS_COOKIE = "shev_dash_dask_dashboard"

    @staticmethod
    def install(app, settings: str | None) -> None:
        import secrets

        from tornado.routing import Matcher, Rule
        from tornado.web import OutputTransform, RequestHandler

        from shev_dash.access import SECURITY_HEADERS, AccessPolicy, token_matches
        config = json.loads(settings) if settings else None
        policy = AccessPolicy(*config["tokens"][:1], view_token=(config["tokens"][1:] or [None])[0]) if config else None
        dashboard_pass = secrets.token_urlsafe(24)

        def token_given(request) -> bool:
            return policy.may_watch(policy.given_token(request.headers, request.query))

        def pass_given(request) -> bool:
            cookie = request.cookies.get(DashboardGate.PASS_COOKIE) if "Cookie" in request.headers else None
            return cookie is not None and token_matches(dashboard_pass, cookie.value)

        def refusal(request) -> tuple[int, str] | None:
            if policy is None:
                return 404, "the Dask dashboard is off (start shev-dash serve with --dask-dashboard)\n"
            refused = policy.refusal(request.headers.get("Host"), request.headers.get("Origin"))
            if refused is not None:
                return refused[0], refused[2] + "\n"
            if request.path.startswith("/proxy/"):
                return 403, "the Dask dashboard's proxy is closed here\n"
            if not (token_given(request) or pass_given(request)):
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
                self.leave_pass = policy is not None and "token=" in request.query and token_given(request)

            def transform_first_chunk(self, status_code, headers, chunk, finishing):
                for name, value in SECURITY_HEADERS.items():
                    headers[name] = "frame-ancestors 'none'" if name == "Content-Security-Policy" else value
                if self.leave_pass:
                    headers.add("Set-Cookie", f"{DashboardGate.PASS_COOKIE}={dashboard_pass}; Path=/; HttpOnly; SameSite=Strict")
                return status_code, headers, chunk

        app.default_router.rules.insert(0, Rule(Refused(), Refuse))
        for application in (app, *getattr(app, "applications", ())):  # the dashboard's bokeh pages are one of its own
            application.transforms.append(Headers)
