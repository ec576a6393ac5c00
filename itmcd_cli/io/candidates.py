"""Candidates kept while ``correct`` runs: ``.OUT.partial/`` beside the output, one model file and one
manifest entry per finished candidate, and the inputs' key, so an interrupted run can be resumed."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from itmcd_cli.errors import ItmcdError
from itmcd_cli.io.model_file import read_model, write_model
from itmcd_cli.model.task import Model


class Partial:
    """The finished candidates of one ``correct`` run toward ``out``; ``key`` identifies its inputs."""

    def __init__(self, out: Path, key: dict):
        self.dir = Path(out).resolve().parent / f".{Path(out).name}.partial"
        self.key = json.loads(json.dumps(key))

    def start(self) -> dict:
        """A fresh run: forget what an earlier one left."""
        shutil.rmtree(self.dir, ignore_errors=True)
        self.dir.mkdir(parents=True)
        (self.dir / "key.json").write_text(json.dumps(self.key, indent=1) + "\n")
        return {}

    def load(self) -> dict[str, tuple[Model, dict]]:
        """The candidates an interrupted run with the same key finished (none if there was no such run)."""
        if not (self.dir / "key.json").exists():
            return self.start()
        if json.loads((self.dir / "key.json").read_text()) != self.key:
            raise ItmcdError("the interrupted run had other inputs or settings; remove it or run without --resume",
                             where=str(self.dir))
        done = {}
        for entry_file in sorted(self.dir.glob("*.entry.json")):
            entry = json.loads(entry_file.read_text())
            done[entry["name"]] = (read_model(self.dir / f"{entry['name']}.model.yaml"), entry)
        return done

    def save(self, model: Model, entry: dict) -> None:
        """Keep one finished candidate (the model first: an entry is only there with its model)."""
        write_model(self.dir / f"{entry['name']}.model.yaml", model)
        tmp = self.dir / f"{entry['name']}.entry.json.tmp"
        tmp.write_text(json.dumps(entry))
        tmp.replace(self.dir / f"{entry['name']}.entry.json")

    def remove(self) -> None:
        shutil.rmtree(self.dir, ignore_errors=True)
