"""A DAQ master for the benchmarks: pyXCP's own DAQ processor on the rig's XCP slave, counting
what it receives (imported only by `shev-dash bench`; pyXCP is in the test extra)."""

from __future__ import annotations

import contextlib


@contextlib.contextmanager
def daq_master(rig, policy, signals: int, event: str = "control"):
    """An XCP slave on the dashboard's rig and a master running one DAQ list of `signals`
    recorded signals (time_s first) on the 10 ms control event or the 1 ms plant `event` (the
    catalogue's signals), as the view token may; yields a dict that counts the samples
    received (`samples`) and, at the end, the slave's lost packets and the rows the hub never
    read (no DAQ for them either)."""
    try:
        from pyxcp.config import create_application_from_config, set_application
        from pyxcp.daq_stim import DaqList, DaqOnlinePolicy
        from pyxcp.master import Master
    except ImportError:
        raise SystemExit("--xcp-signals needs pyXCP (pip install -e '.[test]')") from None
    from ..xcp.a2l import CONTROL_EVENT, PLANT_EVENT, memory_image
    from ..xcp.slave import XcpSlave, key_of
    slave = XcpSlave(rig, policy)
    image = memory_image(rig.runner.params)
    offered = set(rig.runner.step_columns) if event == "plant" else {m.name for m in image.measurements}
    chosen = [m for m in image.measurements if m.name == "time_s"]
    chosen += [m for m in image.measurements if m.name != "time_s" and m.name in offered][:signals - 1]
    counts = {"signals": len(chosen), "event": event, "samples": 0, "lost_dtos": 0, "hub_lost_rows": 0}
    app = create_application_from_config(  # before the DAQ processor: else it reads the command line
        {"Transport": {"Eth": {"host": "127.0.0.1", "port": slave.port, "protocol": "TCP"}},
         "General": {"seed_n_key_function": lambda resource, seed: key_of(policy.view_token or policy.token, resource, seed),
                     "disable_error_handling": True}})
    set_application(app)

    class Count(DaqOnlinePolicy):
        def on_daq_list(self, daq_list, timestamp0, timestamp1, payload):
            counts["samples"] += 1

    collect = Count([DaqList(name="bench", event_num=PLANT_EVENT if event == "plant" else CONTROL_EVENT, stim=False,
                             enable_timestamps=True, priority=0, prescaler=1,
                             measurements=[(m.name, m.address, 0, "F64") for m in chosen])])
    try:
        with Master("eth", config=app, policy=collect) as master:
            master.connect()
            master.cond_unlock("daq")
            collect.setup()
            collect.start()
            yield counts
            collect.stop()
            master.disconnect()
    finally:
        slave.close()
        counts["lost_dtos"] = slave.lost_dtos
        hub = rig.measure.hub
        counts["hub_lost_rows"] = hub.lost_step_rows if event == "plant" else hub.lost_rows
