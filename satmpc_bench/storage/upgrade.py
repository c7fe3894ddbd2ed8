"""Tables of older schema versions in today's form (version 3), as they are read.

Version 2 wrote a sample's class as a comma-joined string ("upper,none") and retries as
text ("Solve_Succeeded (retry from phase-1 solution)" in first_status, "NLP 4 (retry from
shifted plan); ..." in a trajectory's detail); version 3 stores the class as a list and
retries as fields. Runs are immutable files: they are not rewritten, they are read into
the new form here (a version-1 run has version 2's forms, and fewer columns).
"""

from __future__ import annotations

from typing import Any

import pandas as pd

_RETRY_TEXT = " (retry from "  # how version-2 runs wrote a retry into a status or detail


def upgraded(name: str, df: pd.DataFrame) -> pd.DataFrame:
    """A version-1 or -2 table in version 3's form: the class as a list (null where the
    sample has no first NLP), retries as fields (parsed from the text they were). Only
    what is there in the old form is changed: a damaged table stays for the checks that
    follow to name."""
    df = df.copy()
    if name == "samples" and "bound" in df:
        ok = df["status"] == "ok" if "status" in df else pd.Series(True, index=df.index)
        classes = [(b.split(",") if keep else None) if isinstance(b, str) else b
                   for b, keep in zip(df["bound"], ok, strict=True)]  # fmt: skip
        df["bound"] = pd.Series(classes, index=df.index, dtype=object)
    if name == "samples" and "first_status" in df:
        parts = [_split_retry(v) for v in df["first_status"].astype(object)]
        df["first_status"] = [p[0] for p in parts]
        df["first_retried_from"] = [p[1] for p in parts]
    if name == "trajectories" and "detail" in df:
        nlps: list[list[int]] = []
        starts: list[list[str]] = []
        details: list[Any] = []
        for text in df["detail"]:
            got = _retry_notes(text)
            nlps.append([n for n, _ in got or []])
            starts.append([s for _, s in got or []])
            details.append(text if got is None else "")
        df["detail"] = details
        df["retried_nlps"] = nlps
        df["retried_from"] = starts
    return df


def _split_retry(status: Any) -> tuple[Any, str | None]:
    """("Solve_Succeeded", "phase-1 solution") from "Solve_Succeeded (retry from phase-1
    solution)"; a status without a retry unchanged, with None."""
    if not isinstance(status, str) or _RETRY_TEXT not in status or not status.endswith(")"):
        return status, None
    head, _, start = status.partition(_RETRY_TEXT)
    return head, start[:-1]


def _retry_notes(detail: Any) -> list[tuple[int, str]] | None:
    """[(4, "shifted plan"), ...] from a version-2 detail "NLP 4 (retry from shifted
    plan); ..."; None where the detail is something else (a failure's status)."""
    if not isinstance(detail, str) or not detail.startswith("NLP "):
        return None
    out = []
    for note in detail.split("; "):
        head, start = _split_retry(note)
        if start is None or not str(head).startswith("NLP ") or not head[4:].isdigit():
            return None
        out.append((int(head[4:]), start))
    return out
