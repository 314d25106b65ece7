"""`shev-dash fmu` and `shev-dash controller`: the plant as an FMU, the built-in controller on a CAN bus."""

from __future__ import annotations

from .options import SPEC_OPTIONS, can_options, load_vehicle, soc_value, strategy_name


def add_parsers(sub) -> dict:
    fmu = sub.add_parser("fmu", help="the plant as an FMI 2.0 co-simulation FMU (pythonfmu)")
    fmu_sub = fmu.add_subparsers(dest="fmu_command", required=True)
    export = fmu_sub.add_parser("export", help="write plant.fmu: the controller's commands (or the pedals) in, the measurement out")
    export.add_argument("out", help="the FMU file (.fmu)")
    export.add_argument("--vehicle", help="vehicle parameter file (TOML); default: the built-in series hybrid")
    export.add_argument("--set", dest="overrides", default=[], **{k: v for k, v in SPEC_OPTIONS["overrides"].items() if k != "flags"})
    export.add_argument("--inputs", choices=("commands", "pedals"), default="commands",
                        help="commands: the controller stays outside (default); pedals: the built-in controller inside")
    export.add_argument("--soc0", type=soc_value, default=0.7, help="initial SOC (default 0.7)")

    controller = sub.add_parser("controller", help="the built-in controller on a CAN bus, answering a plant "
                                                   "(`run|serve --controller can` on the other end)")
    controller.add_argument("--vehicle", help="vehicle parameter file (TOML)")
    controller.add_argument("--strategy", type=strategy_name, help="energy-management strategy (default from the vehicle file)")
    can_options(controller)
    controller.add_argument("--write-dbc", metavar="FILE",
                            help="only write the frames' DBC (made from the bus' signal table) to FILE and exit: "
                                 "the file to give an ECU's or a pedal box's tools")
    return {"fmu": cmd_fmu, "controller": cmd_controller}


def cmd_fmu(a) -> int:
    from ..hil.fmu import export_fmu
    from sim_core.params import parse_override
    changes = dict(parse_override(text) for text in a.overrides)
    out = export_fmu(load_vehicle(a).with_overrides(changes), a.out, inputs=a.inputs, soc0=a.soc0)
    print(f"FMI 2.0 co-simulation FMU written to {out} (inputs: {a.inputs}); load it with any FMI master, e.g. fmpy")
    return 0


def cmd_controller(a) -> int:
    import threading
    from ..hil.can_link import CanSchema, ReferenceController, open_bus
    if a.write_dbc:
        from ..hil.frames import write_dbc
        print(f"the frames' DBC written to {write_dbc(a.write_dbc)}")
        return 0
    params = load_vehicle(a)
    if a.strategy is not None:
        params = params.with_overrides({"controller.strategy": a.strategy})
    reference = ReferenceController(open_bus(a.can_interface, a.can_channel), params, CanSchema(a.can_dbc, a.can_mapping))
    print(f"controller ({params.controller.strategy}) on {a.can_interface} {a.can_channel}: answering the plant; "
          "Ctrl-C stops", flush=True)
    stop = threading.Event()
    try:
        reference.serve(stop)
    except KeyboardInterrupt:
        pass
    finally:
        reference.bus.shutdown()
        print(f"answered {reference.answered} steps ({reference.bad_checksum} frames with a bad checksum dropped)")
    return 0
