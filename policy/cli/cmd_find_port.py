"""``palpate find-port``: list serial ports and the Dynamixel servos answering on them.

Every port pyserial lists (plus the paths given with ``--ports``) is shown;
each is opened through the real dynamixel-sdk and scanned at every baud
rate asked for, with one broadcast ping per rate (about 1 s each at 57600
baud: the SDK waits for all 252 possible IDs), or with a ping per ID when
``--ids`` is given (about 36 ms per absent ID).  Exit code 0 when at least
one servo answered, 1 when none did.
"""

from __future__ import annotations

import argparse
import logging
from collections.abc import Sequence
from dataclasses import dataclass

from palpate.drivers import require_extra
from palpate.errors import UserError
from palpate.actuators.base import ActuatorError, CommunicationError
from palpate.actuators.dynamixel_config import SDK_BAUD_RATES
from palpate.actuators.dynamixel_tables import model_name

#: Dynamixel Baud Rate register settings the SDK can open, most common first
DEFAULT_BAUDS = (57600, 1_000_000, 115200, 2_000_000, 3_000_000, 4_000_000, 9600)

_log = logging.getLogger(__name__)


@dataclass(frozen=True)
class FoundServo:
    """One servo that answered a ping."""

    port: str
    baud: int
    id: int
    model_number: int
    firmware: int | None

    @property
    def model(self) -> str:
        return model_name(self.model_number)


def parse_ids(text: str) -> tuple[int, ...]:
    """``"0-20"``, ``"1,2,5"`` or ``"1-3,7"`` -> sorted distinct IDs within 0..252."""
    ids: set[int] = set()
    for part in text.split(","):
        part = part.strip()
        try:
            if "-" in part:
                first, last = (int(v) for v in part.split("-", 1))
                ids.update(range(first, last + 1))
            else:
                ids.add(int(part))
        except ValueError:
            raise UserError(f"--ids: expected IDs like 0-20 or 1,2,5, got {text!r}") from None
    if not ids or min(ids) < 0 or max(ids) > 252:
        raise UserError(f"--ids: IDs must lie within 0..252, got {text!r}")
    return tuple(sorted(ids))


def list_ports(extra: Sequence[str] = ()) -> list[tuple[str, str]]:
    """(device, description) of every port pyserial lists, then the extra paths not already listed."""
    list_ports_module = require_extra("serial.tools.list_ports", "dynamixel", "find-port")
    ports = [(p.device, p.description or "n/a") for p in list_ports_module.comports()]
    known = {device for device, _ in ports}
    ports += [(path, "given") for path in extra if path not in known]
    return ports


def scan_port(port: str, bauds: Sequence[int], ids: Sequence[int] | None = None) -> list[FoundServo]:
    """Servos answering on ``port`` at each baud rate (broadcast ping, or one ping per ID).

    Raises
    ------
    CommunicationError
        When the port cannot be opened (one line naming the port and why).
    """
    require_extra("dynamixel_sdk", "dynamixel", "find-port")
    from palpate.actuators.dynamixel import DynamixelBus

    bus = DynamixelBus(port, bauds[0], retries=0)
    bus.open()
    found: list[FoundServo] = []
    try:
        for baud in bauds:
            bus.set_baud(baud)
            if ids is None:
                answers = bus.broadcast_ping()
                found += [FoundServo(port, baud, i, m, f) for i, (m, f) in sorted(answers.items())]
                continue
            for dxl_id in ids:
                try:
                    number = bus.ping(dxl_id)
                except CommunicationError:
                    continue
                try:
                    firmware: int | None = bus.read(dxl_id, 6, 1, allow_alert=True)
                except ActuatorError:
                    firmware = None
                found.append(FoundServo(port, baud, dxl_id, number, firmware))
    finally:
        bus.close()
    return found


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--ports", nargs="+", default=[], metavar="PATH",
                        help="more ports to list and scan besides those pyserial finds (e.g. /dev/ttyUSB0)")
    parser.add_argument("--only", action="store_true", help="scan only the --ports paths (still list the others)")
    parser.add_argument("--bauds", nargs="+", type=int, default=list(DEFAULT_BAUDS), metavar="BAUD",
                        help=f"baud rates to try (default: {' '.join(map(str, DEFAULT_BAUDS))})")
    parser.add_argument("--ids", default=None, metavar="RANGE",
                        help="ping these IDs one by one (e.g. 0-20 or 1,2) instead of a broadcast ping")


def run(args: argparse.Namespace) -> int:
    bad = [b for b in args.bauds if b not in SDK_BAUD_RATES]
    if bad:
        raise UserError(f"--bauds: {bad} not accepted by the SDK; use {', '.join(map(str, SDK_BAUD_RATES))}")
    if args.only and not args.ports:
        raise UserError("--only needs --ports")
    ids = parse_ids(args.ids) if args.ids is not None else None
    ports = list_ports(args.ports)
    if not ports:
        print("no serial ports found (is the adapter plugged in?)")
        return 1
    total = 0
    for device, description in ports:
        print(f"{device}  {description}")
        if args.only and device not in args.ports:
            print("  not scanned (--only)")
            continue
        try:
            found = scan_port(device, args.bauds, ids)
        except CommunicationError as exc:
            print(f"  {exc}")
            continue
        for servo in found:
            firmware = "?" if servo.firmware is None else servo.firmware
            print(f"  {servo.baud} baud: ID {servo.id}  {servo.model} (model {servo.model_number}, firmware {firmware})")
        if not found:
            print(f"  no servo answered at {', '.join(map(str, args.bauds))} baud")
        total += len(found)
    print(f"{total} servo(s) found")
    return 0 if total else 1
