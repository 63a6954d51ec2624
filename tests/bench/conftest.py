"""At the end of a benchmark run, issue 11's goals beside what the run measured (goals.py)."""

from __future__ import annotations

from tests.bench import goals


def pytest_terminal_summary(terminalreporter) -> None:
    terminalreporter.section("issue 11 goals")
    for line in goals.table():
        terminalreporter.write_line(line)
