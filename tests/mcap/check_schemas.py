#!/usr/bin/env python3
"""Reads an MCAP recording with the `mcap` package and checks every channel's schema.

For each channel: a schema must be present (encoding `jsonschema`), and every message must
decode (JSON, or CBOR with `cbor2`) and validate against it (`jsonschema`). Prints one JSON
document: {"channels": {topic: {"schema", "encoding", "messages"}}, "errors": [...]} and exits 1
when anything failed. Used by crates/cli/tests/cli_commands.rs.
"""

import json
import sys

import cbor2
import jsonschema
from mcap.reader import make_reader


def main(path):
    channels, errors, validators = {}, [], {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages():
            c = channels.setdefault(
                channel.topic,
                {
                    "schema": schema.name if schema else None,
                    "schema_encoding": schema.encoding if schema else None,
                    "encoding": channel.message_encoding,
                    "messages": 0,
                },
            )
            c["messages"] += 1
            if schema is None or schema.encoding != "jsonschema":
                errors.append(f"{channel.topic}: no jsonschema schema")
                continue
            if schema.id not in validators:
                doc = json.loads(schema.data)
                jsonschema.validators.validator_for(doc).check_schema(doc)
                validators[schema.id] = jsonschema.validators.validator_for(doc)(doc)
            if channel.message_encoding == "json":
                body = json.loads(message.data)
            elif channel.message_encoding == "cbor":
                body = cbor2.loads(message.data)
            else:
                errors.append(f"{channel.topic}: encoding {channel.message_encoding}")
                continue
            for e in validators[schema.id].iter_errors(body):
                if len(errors) < 20:
                    errors.append(f"{channel.topic}: {e.message} at {list(e.absolute_path)}")
            if channel.topic == "/foxglove/victims" and "entities" in body:
                c["entities"] = max(c.get("entities", 0), len(body["entities"]))
    print(json.dumps({"channels": channels, "errors": errors}))
    return 1 if errors else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
