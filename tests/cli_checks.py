"""What the hostile-input tests share: a scenario file written as given (lone surrogates
too) and the CLI's promise for bad input, one line on stderr and an exit code."""

from pathlib import Path

from hsvs_drake.cli import main

SHORT_TRUTH = "feedback: truth\nsimulation: {duration_s: 0.6}\nevaluation: {start_s: 0.2}\n"


def write(tmp_path: Path, text: str, name: str = "s.yaml") -> Path:
    f = tmp_path / name
    f.write_text(text, encoding="utf-8", errors="surrogatepass")
    return f


def one_line(argv: list, capsys, code: int = 2) -> tuple[str, str]:
    """Run the CLI; assert its exit code and a single stderr line without a traceback."""
    assert main([str(a) for a in argv]) == code
    captured = capsys.readouterr()
    assert captured.err.count("\n") == 1 and "Traceback" not in captured.err, captured.err
    return captured.err, captured.out
