"""``evjax params``: print a complete vehicle file, or check one (:mod:`evjax.vehicle_file`)."""

from __future__ import annotations

from evjax.cli.common import UsageError


def cmd_params(args) -> int:
    """``params show [--preset NAME] [--tire MODEL]`` prints a file; ``params check FILE`` validates one."""
    from evjax.vehicle_file import (
        VehicleFileError,
        format_vehicle_file,
        preset_params,
        read_vehicle_file,
        tire_model_name,
    )

    if args.action == "show":
        try:
            params = preset_params(args.preset, tire=args.tire)
        except VehicleFileError as exc:
            raise UsageError(f"--preset: {exc}") from None
        print(format_vehicle_file(params, preset=args.preset), end="")
        return 0
    try:
        params = read_vehicle_file(args.file)
    except (VehicleFileError, FileNotFoundError) as exc:
        raise UsageError(str(exc)) from None
    v = params.vehicle
    print(f"{args.file}: ok (m = {float(v.m):g} kg, lF = {float(v.lf):g} m, lR = {float(v.lr):g} m, "
          f"{tire_model_name(params.tire)} tire)")
    return 0
