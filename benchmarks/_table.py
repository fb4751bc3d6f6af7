"""Markdown rendering of a benchmark's result dict (see benchmarks/README.md)."""


def markdown(result: dict) -> str:
    cols = result["columns"]
    lines = [f"### {result['title']}", "", "| " + " | ".join(cols) + " |",
             "|" + "|".join("---" for _ in cols) + "|"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in result["rows"]]
    if result.get("notes"):
        lines += ["", result["notes"]]
    return "\n".join(lines) + "\n"
