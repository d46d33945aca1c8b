#!/usr/bin/env python
"""Test certificates for the mesh's TLS: a CA, a router certificate and one client certificate per
principal (launcher, world, muav, uav<ID>); see companion/mesh/certs.py and docs/security.md.

    .venv/bin/python scripts/make_test_certs.py --out certs/ --uavs 1 2 3 4 5 --host 10.0.0.1

For a whole mission folder (certificates + passwords + router ACL + per-principal settings and JSON5
files): .venv/bin/python -m companion.mesh.security --out DIR --mission m0 --uavs 1 2 3 4 5 --host 10.0.0.1
"""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from companion.mesh.certs import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
