"""`shev-dash fmu` and `shev-dash controller`: the plant as an FMU, the built-in controller on a CAN bus."""

from __future__ import annotations

from .options import can_options, soc_value, strategy_name, vehicle_options


def add_parsers(sub) -> dict:
    fmu = sub.add_parser("fmu", help="the plant as an FMI 2.0 co-simulation FMU (pythonfmu)")
    fmu_sub = fmu.add_subparsers(dest="fmu_command", required=True)
    export = fmu_sub.add_parser("export", help="write plant.fmu: the controller's commands (or the pedals) in, the measurement out")
    export.add_argument("out", help="the FMU file (.fmu)")
    vehicle_options(export)
    export.add_argument("--inputs", choices=("commands", "pedals"), default="commands",
                        help="commands: the controller stays outside (default); pedals: the built-in controller inside")
    export.add_argument("--soc0", type=soc_value, default=0.7, help="initial SOC (default 0.7)")

    controller = sub.add_parser("controller", help="the built-in controller on a CAN bus, answering a plant "
                                                   "(`run|serve --controller can` on the other end)")
    controller.add_argument("--vehicle", help="vehicle parameter file (TOML)")
    controller.add_argument("--strategy", type=strategy_name, help="energy-management strategy (default from the vehicle file)")
    can_options(controller)
    return {"fmu": cmd_fmu, "controller": cmd_controller}


def cmd_fmu(a) -> int:
    from ..studies.batch import prepare_params
    from ..hil.fmu import export_fmu
    out = export_fmu(prepare_params(a.vehicle, a.overrides), a.out, inputs=a.inputs, soc0=a.soc0)
    print(f"FMI 2.0 co-simulation FMU written to {out} (inputs: {a.inputs}); load it with any FMI master, e.g. fmpy")
    return 0


def cmd_controller(a) -> int:
    import threading
    from ..studies.batch import prepare_params
    from ..hil.can_link import CanSchema, ReferenceController, open_bus
    params = prepare_params(a.vehicle, (), a.strategy)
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
