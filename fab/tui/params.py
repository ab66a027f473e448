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
    and the focused parameter's meaning in full.

    A typed value is checked at every key (an invalid one is flagged at once) but takes effect only
    when it is committed: Enter, or leaving the field. Then, if valid, ``ParamPanel.Changed`` is
    posted; ``values`` only ever holds valid committed values. A switch or a dropdown commits when it
    is changed. ``check(name, value)`` (optional) may refuse a value the range alone allows, by
    raising ValueError (e.g. the pipeline's own dataclass checks)."""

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

    def __init__(self, specs: list[ParamSpec], *, fill: bool = False, check=None, **kwargs):
        """``fill``: take the height there is and scroll the rows in it (many parameters)."""
        super().__init__(**kwargs)
        self.specs = {s.name: s for s in specs}
        self.values = {s.name: s.value for s in specs}
        self.check = check
        self.invalid: dict[str, str] = {}  # name → why the text on screen is not a value
        self._help = ""
        if fill:
            self.add_class("-fill")

    def compose(self) -> ComposeResult:
        with VerticalScroll(classes="p-rows"):
            for spec in self.specs.values():
                yield ParamRow(spec)
        yield Label("", classes="p-note")  # the first input error, else the focused parameter's meaning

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
        """Show ``value`` for ``name`` (e.g. a focal depth picked on the image): committed as is."""
        self.values[name] = value
        widget = self.query_one(f"#p-{name}")
        with widget.prevent(Input.Changed, Switch.Changed, Select.Changed):
            if isinstance(widget, Input):
                widget.value = format_value(value)
            else:
                widget.value = value
        self._flag(name, widget, "")
        if notify:
            self.post_message(self.Changed(self, name, value))

    def errors(self) -> list[str]:
        """Commit every field whose text is not committed yet; the reasons of those still invalid."""
        for widget in self.query(Input):
            name = self._name_of(widget)
            if name:
                self._commit(name, widget.value, widget)
        return list(self.invalid.values())

    def _parse(self, name: str, raw):
        value = parse_value(self.specs[name], raw) if isinstance(raw, str) else raw
        if self.check is not None:
            try:
                self.check(name, value)
            except TypeError as err:
                raise ValueError(str(err)) from None
        return value

    def _flag(self, name: str, widget, why: str) -> None:
        widget.set_class(bool(why), "-invalid")
        if why:
            self.invalid[name] = why
        else:
            self.invalid.pop(name, None)
        self._show_note()

    def _validate(self, name: str, raw, widget):
        """Flag or unflag the field; the value if it is one, else None (and the reason shown)."""
        try:
            value = self._parse(name, raw)
        except ValueError as err:
            self._flag(name, widget, str(err))
            return None, False
        self._flag(name, widget, "")
        return value, True

    def _commit(self, name: str, raw, widget) -> bool:
        value, ok = self._validate(name, raw, widget)
        if ok and value != self.values.get(name):
            self.values[name] = value
            self.post_message(self.Changed(self, name, value))
        return ok

    def _show_note(self) -> None:
        note = self.query_one(".p-note", Label)
        error = next(iter(self.invalid.values()), "")
        text = error or self._help
        if getattr(self, "_note_text", None) != (text, bool(error)):  # an update lays the screen out again
            self._note_text = (text, bool(error))
            note.set_class(bool(error), "-error")
            note.update(text)

    def _name_of(self, widget) -> str | None:
        wid = widget.id or ""
        return wid[2:] if wid.startswith("p-") and wid[2:] in self.specs else None

    def on_input_changed(self, event: Input.Changed) -> None:
        """A key in a field: checked and flagged at once, but not taken yet."""
        name = self._name_of(event.input)
        if name:
            event.stop()
            self._validate(name, event.value, event.input)

    def on_input_submitted(self, event: Input.Submitted) -> None:
        """Enter: the value is taken and it is on to the next parameter, as in a form (an invalid
        value keeps the focus where it is)."""
        name = self._name_of(event.input)
        if name:
            event.stop()
            if self._commit(name, event.value, event.input):
                self.screen.focus_next()

    def on_input_blurred(self, event: Input.Blurred) -> None:
        """Leaving the field takes the value too."""
        name = self._name_of(event.input)
        if name:
            event.stop()
            self._commit(name, event.value, event.input)

    def on_switch_changed(self, event: Switch.Changed) -> None:
        name = self._name_of(event.switch)
        if name:
            event.stop()
            self._commit(name, bool(event.value), event.switch)

    def on_select_changed(self, event: Select.Changed) -> None:
        name = self._name_of(event.select)
        if name:
            event.stop()
            self._commit(name, event.value, event.select)
