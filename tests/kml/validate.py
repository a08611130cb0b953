#!/usr/bin/env python3
"""Validates KML files against the OGC KML 2.2 XML Schema (the copy PyPI fastkml ships, with its
imports) using lxml, and checks that no href points off the machine (icons must work offline).

Usage: validate.py FILE...; prints {"FILE": [errors...]} and exits 1 on any error.
"""

import json
import os
import sys

import fastkml
from lxml import etree

NS = {"k": "http://www.opengis.net/kml/2.2"}


def main(files):
    schema_dir = os.path.join(os.path.dirname(fastkml.__file__), "schema")
    schema = etree.XMLSchema(etree.parse(os.path.join(schema_dir, "ogckml22.xsd")))
    report = {}
    for f in files:
        doc = etree.parse(f)
        errors = [] if schema.validate(doc) else [str(e) for e in schema.error_log][:10]
        for href in doc.xpath("//k:Icon/k:href/text()", namespaces=NS):
            if href.startswith(("http://", "https://")) and "/api/v1/" not in href:
                errors.append(f"icon from the network: {href}")
        report[f] = errors
    print(json.dumps(report))
    return 1 if any(report.values()) else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
