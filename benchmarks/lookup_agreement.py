"""Two lookup tables of the same preset side by side: which cells and claims come out the same.

Each argument is a ``lookup_table.json`` that ``selflearn report --grid ...`` wrote (the report folder's,
or the package's). The two tables usually come from stores of the same preset and seeds run on two
machines: on another CPU or BLAS the batched kernels round differently in the last bits, learning curves
part after a few hundred updates, and the cells' numbers differ, so the question is not whether the
numbers are equal but whether the table's picks and the claims' verdicts are.

Per cell of the table: each side's winner (method, memory; exploration, batch), whether it is within
noise of its runner-up, and one verdict:

* ``same``: the same method and memory win on both sides;
* ``same method``: the method agrees, the memory does not;
* ``differs, a tie``: different winners, and at least one side marks its winner within noise of the
  runner-up (a tie broken the other way);
* ``differs``: different winners, each decided beyond noise on its side.

Per claim of the paper: each side's verdict and estimate with its interval, and whether the verdicts agree.

    python benchmarks/lookup_agreement.py A/lookup_table.json B/lookup_table.json [--names A,B]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import bench_args

from selflearn.core.errors import UserError


def _load(path: str) -> dict:
    try:
        doc = json.loads(Path(path).read_text())
    except OSError as e:
        raise UserError(f"{path}: cannot be read ({e.strerror}); give a lookup_table.json written by selflearn report") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise UserError(f"{path} is not a lookup table ({e}); give a lookup_table.json written by "
                        "selflearn report") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("table"), list) or not isinstance(doc.get("claims"), list):
        raise UserError(f"{path} has no 'table' and 'claims'; give a lookup_table.json written by "
                        "selflearn report")
    return doc


def _cell(e: dict) -> tuple:
    return e["action_space"], e["state_space"], e["reward"]


def cell_verdict(a: dict, b: dict) -> str:
    """The verdict of one cell of two tables (module docstring)."""
    wa, wb = a.get("winner"), b.get("winner")
    if wa is None or wb is None:
        return "not measured"
    if (wa["method"], wa["memory"]) == (wb["method"], wb["memory"]):
        return "same"
    if wa["method"] == wb["method"]:
        return "same method"
    return "differs, a tie" if a.get("within_noise") or b.get("within_noise") else "differs"


def compare(doc_a: dict, doc_b: dict) -> dict:
    """Cell and claim rows of two lookup documents, and the counts of their verdicts."""
    cells_b = {_cell(e): e for e in doc_b["table"]}
    cells = []
    for ea in doc_a["table"]:
        eb = cells_b.get(_cell(ea))
        if eb is None:
            raise UserError(f"the second table has no cell {_cell(ea)}; compare tables of one preset")
        cells.append(dict(cell=_cell(ea), a=ea, b=eb, verdict=cell_verdict(ea, eb)))
    claims_b = {c["claim"]: c for c in doc_b["claims"]}
    claims = [dict(claim=ca["claim"], a=ca, b=claims_b.get(ca["claim"]),
                   same=claims_b.get(ca["claim"], {}).get("verdict") == ca["verdict"]) for ca in doc_a["claims"]]
    counts: dict[str, int] = {}
    for c in cells:
        counts[c["verdict"]] = counts.get(c["verdict"], 0) + 1
    return dict(cells=cells, claims=claims, cell_counts=counts, claims_same=sum(c["same"] for c in claims))


def _winner(e: dict) -> str:
    w = e.get("winner")
    if w is None:
        return "not measured"
    noise = " (within noise)" if e.get("within_noise") else ""
    return f"{w['method']}, {w['memory']} ({w['exploration']}, {w['batch_size']}){noise}"


def markdown(result: dict, names: tuple[str, str]) -> str:
    a, b = names
    lines = [f"| action | state | reward | {a} | {b} | verdict |", "|---|---|---|---|---|---|"]
    for c in result["cells"]:
        action, state, reward = c["cell"]
        lines.append(f"| {action} | {state} | {reward} | {_winner(c['a'])} | {_winner(c['b'])} | {c['verdict']} |")
    counts = ", ".join(f"{v} {k}" for k, v in sorted(result["cell_counts"].items()))
    lines += ["", f"Cells: {counts} (of {len(result['cells'])}).", "",
              f"| the paper's claim | {a} | {b} | same verdict |", "|---|---|---|---|"]
    for c in result["claims"]:
        other = "not in the second table" if c["b"] is None else f"{c['b']['verdict']}: {c['b']['text']}"
        lines.append(f"| {c['claim']} | {c['a']['verdict']}: {c['a']['text']} | {other} | "
                     f"{'yes' if c['same'] else 'no'} |")
    lines += ["", f"Claims with the same verdict: {result['claims_same']} of {len(result['claims'])}."]
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("first", help="a lookup_table.json")
    ap.add_argument("second", help="another lookup_table.json of the same preset")
    ap.add_argument("--names", default="first,second", help="the two columns' names, comma-separated")
    a = ap.parse_args()
    names = tuple(n.strip() for n in a.names.split(","))
    if len(names) != 2 or not all(names):
        ap.error(f"--names takes two names, comma-separated (got {a.names!r})")
    doc_a, doc_b = _load(a.first), _load(a.second)
    print(f"# {names[0]}: {doc_a.get('source', a.first)}; {names[1]}: {doc_b.get('source', a.second)}")
    print(markdown(compare(doc_a, doc_b), names), end="")


if __name__ == "__main__":
    bench_args.run(main)
