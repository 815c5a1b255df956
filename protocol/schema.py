"""JSON Schema of every message, for clients not written in Python (C#, Unity).

    python -m pihr.protocol.schema [DIR]     # writes DIR/<type>.json (default protocol/schema/)
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from pihr.protocol.messages import CLIENT_MESSAGES, PROTOCOL_VERSION, SERVER_MESSAGES

SCHEMA_DIR = Path(__file__).resolve().parent / "schema"


def schemas() -> dict[str, dict]:
    """File name → JSON Schema, one per message, plus an index."""
    out: dict[str, dict] = {}
    index = {"protocol": PROTOCOL_VERSION, "client_to_server": [], "server_to_client": []}
    for direction, models in (("client_to_server", CLIENT_MESSAGES), ("server_to_client", SERVER_MESSAGES)):
        for model in models:
            kind = model.model_fields["type"].default
            schema = model.model_json_schema(mode="validation")
            # ``type`` has a default in the models (to build them), but on the wire it is required.
            schema["required"] = ["type"] + [r for r in schema.get("required", []) if r != "type"]
            schema["$id"] = f"pihr/protocol/{PROTOCOL_VERSION}/{kind}.json"
            schema["x-pihr-direction"] = direction
            out[f"{kind}.json"] = schema
            index[direction].append(kind)
    out["index.json"] = index
    return out


def render(schema: dict) -> str:
    return json.dumps(schema, indent=2, sort_keys=True, ensure_ascii=False) + "\n"


def write(directory: Path = SCHEMA_DIR) -> list[Path]:
    directory.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, schema in schemas().items():
        path = directory / name
        path.write_text(render(schema), encoding="utf-8")
        paths.append(path)
    return paths


if __name__ == "__main__":
    for p in write(Path(sys.argv[1]) if len(sys.argv) > 1 else SCHEMA_DIR):
        print(p)
