"""Writes the network's preset configs (godeform.model.paper() and tiny()) as JSON, for
the Rust side (`godeform bench model`) and for users starting from a preset.

    ~/.cache/godeform/venv/bin/python assets/configs/make.py
"""

from pathlib import Path

from godeform.model import paper, tiny

HERE = Path(__file__).parent

if __name__ == "__main__":
    for preset in (paper, tiny):
        (HERE / f"{preset.__name__}.json").write_text(preset().to_json())
