"""The typed profile classes against the schema table: a key, type or order that drifts is caught."""

from __future__ import annotations

import dataclasses

import pytest

import profiles
from profiles import schema, types


def test_loaded_profiles_are_the_typed_classes():
    p = profiles.load_printer("ultimaker2")
    assert type(p) is types.Printer and type(p.machine) is types.PrinterMachine
    assert p.machine.origin_at_center is False  # the schema's default, filled in by the loader
    assert type(profiles.load_material("pla").material) is types.MaterialMaterial


@pytest.mark.parametrize("change", ["drop", "retype", "reorder"])
def test_a_section_that_drifts_from_the_schema_is_refused(change):
    fields = [(f.name, f.type) for f in dataclasses.fields(types.PrinterLimits)]
    if change == "drop":
        fields = fields[:-1]
    elif change == "retype":
        fields[0] = (fields[0][0], "int")
    else:
        fields = fields[::-1]
    drifted = dataclasses.make_dataclass("PrinterLimits", fields, frozen=True)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(types, "PrinterLimits", drifted)
        with pytest.raises(TypeError, match="PrinterLimits"):
            types.checked(types.Printer, schema.PRINTER)


def test_every_schema_type_has_its_annotation():
    assert types.annotation(schema.POINTS) == "tuple[tuple[float, float], ...]"
    assert types.annotation(list[schema.POINTS]) == "tuple[tuple[tuple[float, float], ...], ...]"
