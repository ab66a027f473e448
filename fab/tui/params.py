"""A parameter panel built from data: one row per parameter with its value, unit and meaning.

The rows come from ``ParamSpec`` records, which the steps build from the pipeline's own parameter
descriptions (``ReliefParams.describe()``, the mesh and slice settings), so a parameter added to the
pipeline appears here without UI code.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from textual.app import ComposeResult
from textual.containers import Horizontal, Vertical, VerticalScroll
from textual.message import Message
from textual.widgets import Input, Label, Select, Switch


@dataclass(frozen=True)
class ParamSpec:
    name: str
    value: Any
    label: str = ""
    unit: str = ""
    meaning: str = ""
    low: float | None = None
    high: float | None = None
    choices: tuple = field(default_factory=tuple)
    optional: bool = False  # empty means None ("automatic"), e.g. a focal depth left to the pipeline
    type_: type | None = None  # the value's type when the value is None

    @property
    def kind(self) -> type:
        return self.type_ or type(self.value)


def parse_value(spec: ParamSpec, text: str):
    """The typed value of ``text`` for ``spec``; ValueError with a readable reason if it is not one."""
    text = text.strip()
    if spec.optional and not text:
        return None
    if spec.kind is bool:
        return text.lower() in ("1", "true", "yes", "on")
    if spec.kind is str:
        return text
    try:
        value = int(text) if spec.kind is int else float(text)
    except ValueError:
        raise ValueError(f"{spec.label or spec.name}: '{text}' is not {'a whole number' if spec.kind is int else 'a number'}") from None
    if value != value or value in (float("inf"), float("-inf")):
        raise ValueError(f"{spec.label or spec.name}: must be a finite number")
    if spec.low is not None and value < spec.low:
        raise ValueError(f"{spec.label or spec.name}: {value:g} is below the minimum {spec.low:g}")
    if spec.high is not None and value > spec.high:
        raise ValueError(f"{spec.label or spec.name}: {value:g} is above the maximum {spec.high:g}")
    return value


def format_value(value) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)


class ParamRow(Horizontal):
    DEFAULT_CSS = """
    ParamRow { height: 1; width: 1fr; }
    ParamRow .p-label { width: 10; }
    ParamRow Input { width: 9; height: 1; border: none; padding: 0 1; }
    ParamRow Input:focus { border: none; background: $accent 30%; }
    ParamRow Input.-invalid { background: $error 40%; }
    ParamRow Select { width: 16; height: 1; }
    ParamRow Switch, ParamRow Switch:focus { height: 1; border: none; padding: 0; width: 6; }
    ParamRow Switch:focus { background: $accent 30%; }
    ParamRow .p-unit { width: 5; padding: 0 0 0 1; color: $text-muted; }
    ParamRow .p-meaning { width: 1fr; color: $text-muted; text-wrap: nowrap; text-overflow: ellipsis; }
    """

    def __init__(self, spec: ParamSpec):
        super().__init__(id=f"row-{spec.name}")
        self.spec = spec

    def compose(self) -> ComposeResult:
        spec = self.spec
        yield Label(spec.label or spec.name, classes="p-label")
        if spec.choices:
            yield Select([(str(c), c) for c in spec.choices], compact=True, value=spec.value, allow_blank=False, id=f"p-{spec.name}")
        elif spec.kind is bool:
            yield Switch(value=bool(spec.value), id=f"p-{spec.name}")
        else:
            yield Input(format_value(spec.value), compact=True, id=f"p-{spec.name}", select_on_focus=True,
                        placeholder="auto" if spec.optional else "")
        yield Label(spec.unit, classes="p-unit")
        yield Label(spec.meaning, classes="p-meaning")


class ParamPanel(Vertical):
    """Rows of parameters (scrolling when there are more than fit); below them the last input error
    and the focused parameter's meaning in full. Posts ``ParamPanel.Changed`` for each valid change."""

    DEFAULT_CSS = """
    ParamPanel { height: auto; }
    ParamPanel .p-rows { height: auto; }
    ParamPanel.-fill { height: 1fr; }
    ParamPanel.-fill .p-rows { height: 1fr; }
    ParamPanel .p-note { height: auto; width: 1fr; color: $text-muted; }
    ParamPanel .p-note.-error { color: $error; }
    """

    class Changed(Message):
        def __init__(self, panel: "ParamPanel", name: str, value) -> None:
            super().__init__()
            self.panel = panel
            self.name = name
            self.value = value

        @property
        def control(self) -> "ParamPanel":
            return self.panel

    def __init__(self, specs: list[ParamSpec], *, fill: bool = False, **kwargs):
        """``fill``: take the height there is and scroll the rows in it (many parameters)."""
        super().__init__(**kwargs)
        self.specs = {s.name: s for s in specs}
        self.values = {s.name: s.value for s in specs}
        self._error = ""
        self._help = ""
        if fill:
            self.add_class("-fill")

    def compose(self) -> ComposeResult:
        with VerticalScroll(classes="p-rows"):
            for spec in self.specs.values():
                yield ParamRow(spec)
        yield Label("", classes="p-note")  # the last input error, else the focused parameter's meaning

    def on_mount(self) -> None:
        width = min(19, 1 + max((len(s.label or s.name) for s in self.specs.values()), default=8))
        for label in self.query(".p-label"):
            label.styles.width = width
        unit_width = min(10, 2 + max((len(s.unit) for s in self.specs.values()), default=0))
        for label in self.query(".p-unit"):
            label.styles.width = unit_width

    def on_descendant_focus(self, event) -> None:
        """The focused parameter's meaning in full (the row may be too narrow for it)."""
        name = self._name_of(event.widget)
        if name:
            spec = self.specs[name]
            unit = f" [{spec.unit}]" if spec.unit else ""
            self._help = f"{spec.label or spec.name}: {spec.meaning}{unit}"
            self._show_note()

    def set_value(self, name: str, value, *, notify: bool = False) -> None:
        """Show ``value`` for ``name`` (e.g. a focal depth picked on the image)."""
        self.values[name] = value
        widget = self.query_one(f"#p-{name}")
        with widget.prevent(Input.Changed, Switch.Changed, Select.Changed):
            if isinstance(widget, Input):
                widget.value = format_value(value)
            else:
                widget.value = value
        if notify:
            self.post_message(self.Changed(self, name, value))

    def _accept(self, name: str, raw, widget) -> None:
        spec = self.specs[name]
        try:
            value = parse_value(spec, raw) if isinstance(raw, str) else raw
        except ValueError as err:
            widget.add_class("-invalid")
            self._show_error(str(err))
            return
        widget.remove_class("-invalid")
        self._show_error("")
        if value != self.values.get(name):
            self.values[name] = value
            self.post_message(self.Changed(self, name, value))

    def _show_error(self, text: str) -> None:
        if text != self._error:
            self._error = text
            self._show_note()

    def _show_note(self) -> None:
        note = self.query_one(".p-note", Label)
        note.set_class(bool(self._error), "-error")
        note.update(self._error or self._help)

    def _name_of(self, widget) -> str | None:
        wid = widget.id or ""
        return wid[2:] if wid.startswith("p-") and wid[2:] in self.specs else None

    def on_input_changed(self, event: Input.Changed) -> None:
        name = self._name_of(event.input)
        if name:
            event.stop()
            self._accept(name, event.value, event.input)

    def on_input_submitted(self, event: Input.Submitted) -> None:
        """Enter: on to the next parameter, as in a form."""
        if self._name_of(event.input):
            event.stop()
            self.screen.focus_next()

    def on_switch_changed(self, event: Switch.Changed) -> None:
        name = self._name_of(event.switch)
        if name:
            event.stop()
            self._accept(name, bool(event.value), event.switch)

    def on_select_changed(self, event: Select.Changed) -> None:
        name = self._name_of(event.select)
        if name:
            event.stop()
            self._accept(name, event.value, event.select)
