"""The console's modal screens: keys help, task picker, odometer pose, link faults, processes.

Each screen only collects what the operator chose and dismisses with it; the app turns the
result into a request (so screens never reach the backend themselves).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

from rich.text import Text
from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Horizontal, Vertical, VerticalScroll
from textual.screen import ModalScreen
from textual.widgets import Button, Input, Label, OptionList, Static
from textual.widgets.option_list import Option

from tui.state import ProcessInfo

KEYS_HELP: tuple[tuple[str, str], ...] = (
    ("↑ ↓ ← →  or  W S A D", "jog forward / back / left / right (body frame); hold to keep moving"),
    ("7 9 1 3", "jog diagonally (forward-left, forward-right, back-left, back-right)"),
    ("Q  E  (shift+q, e)", "rotate in place counter-clockwise / clockwise"),
    ("space", "stop (a running mission is aborted, braking)"),
    ("+  -", "jog speed up / down"),
    ("T", "teach point: store the odometer pose (replay with `teach replay`)"),
    ("M", "pick a task file (examples/ and the working folder) and start it"),
    ("P", "pause / resume the mission"),
    ("X", "EMERGENCY STOP (latched)"),
    ("R", "reset the emergency stop"),
    ("O", "set the odometer pose"),
    ("F", "link-fault panel: break the serial line on purpose, per direction"),
    (
        "G",
        "add / remove an obstacle 1 m ahead of the robot (its motion, or heading) (in the world)",
    ),
    ("L", "start / stop a recording (MCAP)"),
    ("z  Z  v", "map zoom in / out, follow the robot on/off"),
    ("U", "processes started by `omnilab up`: logs, restart"),
    ("ctrl+s", "save a screenshot (SVG) in the run folder"),
    ("?", "this help"),
    ("q  or  ctrl+c", "quit (stops every process `omnilab up` started)"),
)


class HelpScreen(ModalScreen[None]):
    """Every key of the console."""

    BINDINGS: ClassVar[list[BindingType]] = [Binding("escape,question_mark,q", "dismiss", "close")]

    def compose(self) -> ComposeResult:
        lines = "\n".join(f"[bold]{k:>22}[/]  {v}" for k, v in KEYS_HELP)
        with Vertical(id="dialog"):
            yield Label("[b]omnilab console: keys[/b]")
            yield Static(lines)
            yield Label("[dim]escape or ? closes[/dim]")


def task_files(folders: Sequence[Path]) -> list[Path]:
    """`.task` files in the given folders (one level deep), sorted, without duplicates."""
    seen: dict[Path, None] = {}
    for folder in folders:
        if folder.is_dir():
            for p in sorted(folder.glob("*.task")):
                seen.setdefault(p.resolve(), None)
    return list(seen)


def task_summary(path: Path, width: int = 60) -> str:
    """The first comment line of a task file (what it does), cut to `width`; '' if none."""
    try:
        with path.open(errors="replace") as f:
            for line in f:
                text = line.strip()
                if text.startswith("#"):
                    text = text.lstrip("#").strip()
                    return text if len(text) <= width else text[: width - 1] + "…"
                if text:
                    return ""  # commands before any comment: no description
    except OSError:
        return ""
    return ""


class TaskPicker(ModalScreen[Path | None]):
    """Choose a task file to start."""

    BINDINGS: ClassVar[list[BindingType]] = [Binding("escape", "dismiss_none", "cancel")]

    def __init__(self, files: Sequence[Path], base: Path):
        super().__init__()
        self.files = list(files)
        self.base = base

    def compose(self) -> ComposeResult:
        with Vertical(id="dialog"):
            yield Label("[b]Start a mission[/b]: pick a task file (escape cancels)")
            if not self.files:
                yield Label("no .task files in examples/ or the working folder")
            opts = []
            for p in self.files:
                try:
                    shown = str(p.relative_to(self.base))
                except ValueError:
                    shown = str(p)
                label = Text(shown, style="bold")
                summary = task_summary(p)
                if summary:
                    label.append(f"  {summary}", style="dim")
                opts.append(Option(label, id=str(p)))
            yield OptionList(*opts, id="tasks")

    def on_option_list_option_selected(self, event: OptionList.OptionSelected) -> None:
        self.dismiss(Path(str(event.option.id)))

    def action_dismiss_none(self) -> None:
        self.dismiss(None)


@dataclass(frozen=True)
class PoseChoice:
    x_m: float
    y_m: float
    heading_rad: float


def parse_pose(text: str) -> PoseChoice:
    """'x y heading_deg' (metres, degrees) -> PoseChoice; ValueError with what is wrong."""
    parts = text.replace(",", " ").split()
    if len(parts) != 3:
        raise ValueError("expected three numbers: x [m] y [m] heading [deg], e.g. 0 0 90")
    try:
        x, y, h = (float(p) for p in parts)
    except ValueError:
        raise ValueError(f"not numbers: {text!r}") from None
    if not all(math.isfinite(v) for v in (x, y, h)):
        raise ValueError("numbers must be finite")
    return PoseChoice(x, y, math.radians(h))


class PoseScreen(ModalScreen[PoseChoice | None]):
    """Set the odometer pose (menu 'set pose')."""

    BINDINGS: ClassVar[list[BindingType]] = [Binding("escape", "dismiss_none", "cancel")]

    def __init__(self, initial: str = "0 0 0"):
        super().__init__()
        self.initial = initial

    def compose(self) -> ComposeResult:
        with Vertical(id="dialog"):
            yield Label("[b]Set the odometer pose[/b]: x [m]  y [m]  heading [deg]")
            yield Input(self.initial, id="pose")
            yield Label("", id="pose-error")

    def on_input_submitted(self, event: Input.Submitted) -> None:
        try:
            self.dismiss(parse_pose(event.value))
        except ValueError as exc:
            self.query_one("#pose-error", Label).update(f"[red]{exc}[/red]")

    def action_dismiss_none(self) -> None:
        self.dismiss(None)


FAULT_PRESETS: tuple[tuple[str, str, str], ...] = (
    ("perfect line", "", ""),
    ("noisy (ber 1e-4)", "ber=1e-4", "ber=1e-4"),
    ("lossy (10 % chunks)", "drop=0.1", "drop=0.1"),
    ("garbage bursts", "garbage=0.05", ""),
    ("slow (delay 50 ms)", "delay=50ms,jitter=10ms", "delay=50ms"),
    ("cable cut 3 s", "cut=3s", "cut=3s"),
    ("9600 baud", "baud=9600", "baud=9600"),
)


@dataclass(frozen=True)
class FaultChoice:
    up: str  # IPC-2 -> IPC-1 profile text
    down: str  # IPC-1 -> IPC-2


class FaultScreen(ModalScreen[FaultChoice | None]):
    """Pick the faults of each direction of the serial line, apply or clear."""

    BINDINGS: ClassVar[list[BindingType]] = [Binding("escape", "dismiss_none", "cancel")]

    def __init__(self, up: str = "", down: str = ""):
        super().__init__()
        self.up, self.down = up, down

    def compose(self) -> ComposeResult:
        with Vertical(id="dialog"):
            yield Label("[b]Link faults[/b]: break the serial line on purpose (docs/LINK.md)")
            yield OptionList(
                *[Option(name, id=str(i)) for i, (name, _, _) in enumerate(FAULT_PRESETS)],
                id="presets",
            )
            yield Label("up (IPC-2 → IPC-1), e.g. ber=1e-4,drop=0.05")
            yield Input(self.up, id="up", placeholder="no faults")
            yield Label("down (IPC-1 → IPC-2), e.g. cut=3s@5s")
            yield Input(self.down, id="down", placeholder="no faults")
            yield Label("", id="fault-error")
            with Horizontal(id="buttons"):
                yield Button("Apply", id="apply", variant="primary")
                yield Button("Clear", id="clear", variant="warning")
                yield Button("Cancel", id="cancel")

    def on_option_list_option_selected(self, event: OptionList.OptionSelected) -> None:
        _, up, down = FAULT_PRESETS[int(str(event.option.id))]
        self.query_one("#up", Input).value = up
        self.query_one("#down", Input).value = down

    def _choice(self) -> FaultChoice | None:
        from link.faults import parse_profile
        from omnilab.errors import OmnilabError

        up = self.query_one("#up", Input).value.strip()
        down = self.query_one("#down", Input).value.strip()
        try:
            parse_profile(up, source="up")
            parse_profile(down, source="down")
        except OmnilabError as exc:
            self.query_one("#fault-error", Label).update(f"[red]{exc.format_message()}[/red]")
            return None
        return FaultChoice(up, down)

    def on_input_submitted(self, _event: Input.Submitted) -> None:
        choice = self._choice()
        if choice is not None:
            self.dismiss(choice)

    def on_button_pressed(self, event: Button.Pressed) -> None:
        if event.button.id == "apply":
            choice = self._choice()
            if choice is not None:
                self.dismiss(choice)
        elif event.button.id == "clear":
            self.dismiss(FaultChoice("", ""))
        else:
            self.dismiss(None)

    def action_dismiss_none(self) -> None:
        self.dismiss(None)


class ProcessScreen(ModalScreen[str | None]):
    """The processes `omnilab up` started: state, last log lines, restart. Returns a name."""

    BINDINGS: ClassVar[list[BindingType]] = [Binding("escape", "dismiss_none", "close")]

    def __init__(self, processes: dict[str, ProcessInfo], focus_name: str = ""):
        super().__init__()
        self.processes = processes
        self.focus_name = focus_name

    def compose(self) -> ComposeResult:
        with Vertical(id="dialog"):
            yield Label("[b]Processes[/b] (escape closes)")
            with VerticalScroll():
                for name, p in self.processes.items():
                    state = "running" if p.running else f"DOWN (exit code {p.exit_code})"
                    style = "green" if p.running else "bold red"
                    yield Label(
                        f"[{style}]{name}: {state}[/]  restarts {p.restarts}  log {p.log_path}"
                    )
                    if not p.running or name == self.focus_name:
                        yield Static(p.log_tail or "(empty log)", classes="logtail")
                    yield Button(f"Restart {name}", id=f"restart-{name}")

    def on_button_pressed(self, event: Button.Pressed) -> None:
        bid = event.button.id or ""
        if bid.startswith("restart-"):
            self.dismiss(bid[len("restart-") :])

    def action_dismiss_none(self) -> None:
        self.dismiss(None)
