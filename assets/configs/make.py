"""Writes the network's preset configs (godeform.model.paper() and tiny()) as JSON, for
the Rust side (`godeform bench model`) and for users starting from a preset, and the
paper's training recipe (godeform.train.paper_recipe(), train-paper.json) for
`python -m godeform.train run --config`.

    ~/.cache/godeform/venv/bin/python assets/configs/make.py
"""

from pathlib import Path

from godeform.model import paper, tiny
from godeform.train import paper_recipe

HERE = Path(__file__).parent

if __name__ == "__main__":
    for preset in (paper, tiny):
        (HERE / f"{preset.__name__}.json").write_text(preset().to_json())
    (HERE / "train-paper.json").write_text(paper_recipe().to_json())
