"""EDS files as other vendors write them, made from the project's: CiA 402 fixes the indices, not
the names, nor which optional objects a drive has, nor which PDO maps can be changed."""

from __future__ import annotations

import configparser
from pathlib import Path

from ttbot.config import config_dir

OPTIONAL = ("1003", "1016", "605A", "6065", "6080", "6085", "60C2", "60C5", "6502")


def read(path: Path | None = None) -> configparser.ConfigParser:
    eds = configparser.ConfigParser(interpolation=None)
    eds.optionxform = str  # keys keep their case, as canopen reads them
    eds.read(path or config_dir() / "robot" / "cia402_drive.eds")
    return eds


def write(eds: configparser.ConfigParser, path: Path) -> Path:
    with open(path, "w") as f:
        eds.write(f, space_around_delimiters=False)
    return path


def renamed(eds: configparser.ConfigParser) -> configparser.ConfigParser:
    """Every ParameterName as another vendor spells it ("Position Actual Value 1", ...)."""
    for section in eds.sections():
        if eds.has_option(section, "ParameterName"):
            name = eds.get(section, "ParameterName")
            eds.set(section, "ParameterName", f"{name.title()} 1 (vendor X)")
    return eds


def without_optional(eds: configparser.ConfigParser) -> configparser.ConfigParser:
    """No optional drive objects: no max motor speed, quick-stop ramp, supported modes, ..."""
    for section in list(eds.sections()):
        if section.upper().split("SUB")[0] in OPTIONAL:
            eds.remove_section(section)
    listed = [v for k, v in eds.items("OptionalObjects") if k != "SupportedObjects"]
    kept = [v for v in listed if v.upper().removeprefix("0X") not in OPTIONAL]
    eds.remove_section("OptionalObjects")
    eds.add_section("OptionalObjects")
    eds.set("OptionalObjects", "SupportedObjects", str(len(kept)))
    for k, v in enumerate(kept, start=1):
        eds.set("OptionalObjects", str(k), v)
    return eds


def fixed_mappings(eds: configparser.ConfigParser) -> configparser.ConfigParser:
    """RPDO 1 and TPDO 1 mapped for good by the vendor (read-only entries), TPDO 2 free."""
    for section in eds.sections():
        head = section.upper()
        if head.startswith(("1600SUB", "1A00SUB")):
            eds.set(section, "AccessType", "ro")
    return eds


def variant(kind: str, folder: Path) -> Path:
    """An EDS file of one kind: "renamed", "minimal" (renamed, no optional objects), "fixed"
    (renamed, fixed PDO maps)."""
    eds = renamed(read())
    if kind == "minimal":
        without_optional(eds)
    elif kind == "fixed":
        fixed_mappings(eds)
    return write(eds, folder / f"vendor-{kind}.eds")
