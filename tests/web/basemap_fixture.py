"""Fixtures of the base-map browser test (tests/web/basemap.test.js).

`make OUT.mbtiles ORIGIN_LAT ORIGIN_LON ORIGIN_ALT E N` writes a real MBTiles file (SQLite,
`metadata` and `tiles` tables, TMS rows) with one 256 px PNG tile at zoom 18: magenta, with a
cyan 9x9 px block centred on the point E, N metres (east, north) from the mission origin.
It prints JSON: the point's WGS84 position, its tile, and the ENU positions of the tile's
centre and of a point just outside the tile, for the test to look at on screen.

`refs LAT LON` prints the MGRS (the PyPI `mgrs` package) and UTM (PyPI `utm`) of a position.

The ENU <-> WGS84 conversions here are the textbook ones (ECEF through the WGS84 ellipsoid),
written independently of the server's and the page's, so the test checks the page against them.
"""

import json
import math
import sqlite3
import struct
import sys
import zlib

A = 6378137.0
F = 1 / 298.257223563
E2 = F * (2 - F)
ZOOM = 18
MAGENTA = (255, 0, 255)
CYAN = (0, 255, 255)


def ecef(lat, lon, h):
    la, lo = math.radians(lat), math.radians(lon)
    n = A / math.sqrt(1 - E2 * math.sin(la) ** 2)
    return ((n + h) * math.cos(la) * math.cos(lo), (n + h) * math.cos(la) * math.sin(lo),
            (n * (1 - E2) + h) * math.sin(la))


def geodetic(x, y, z):
    """ECEF to geodetic by fixed-point iteration on the latitude (converges to < 1e-12 rad)."""
    lon = math.atan2(y, x)
    p = math.hypot(x, y)
    lat = math.atan2(z, p * (1 - E2))
    for _ in range(50):
        n = A / math.sqrt(1 - E2 * math.sin(lat) ** 2)
        h = p / math.cos(lat) - n
        lat = math.atan2(z, p * (1 - E2 * n / (n + h)))
    n = A / math.sqrt(1 - E2 * math.sin(lat) ** 2)
    return math.degrees(lat), math.degrees(lon), p / math.cos(lat) - n


def rot(lat0, lon0):
    la, lo = math.radians(lat0), math.radians(lon0)
    return ((-math.sin(lo), math.cos(lo), 0.0),
            (-math.sin(la) * math.cos(lo), -math.sin(la) * math.sin(lo), math.cos(la)),
            (math.cos(la) * math.cos(lo), math.cos(la) * math.sin(lo), math.sin(la)))


def enu_to_geodetic(o, e, n):
    r = rot(o[0], o[1])
    ox = ecef(*o)
    enu = (e, n, 0.0)
    p = [ox[i] + sum(r[j][i] * enu[j] for j in range(3)) for i in range(3)]
    return geodetic(*p)


def geodetic_to_enu(o, lat, lon):
    r = rot(o[0], o[1])
    ox, p = ecef(*o), ecef(lat, lon, o[2])
    d = [p[i] - ox[i] for i in range(3)]
    return [sum(r[j][i] * d[i] for i in range(3)) for j in range(3)]


def merc(lat, lon, z):
    """Fractional XYZ tile coordinates (spherical Web Mercator)."""
    n = 2 ** z
    x = (lon + 180) / 360 * n
    y = (1 - math.log(math.tan(math.pi / 4 + math.radians(lat) / 2)) / math.pi) / 2 * n
    return x, y


def unmerc(x, y, z):
    n = 2 ** z
    return math.degrees(math.atan(math.sinh(math.pi * (1 - 2 * y / n)))), x / n * 360 - 180


def png(rows):
    """A PNG of RGB rows (lists of (r, g, b))."""
    raw = b"".join(b"\x00" + bytes(c for px in row for c in px) for row in rows)

    def chunk(t, d):
        return struct.pack(">I", len(d)) + t + d + struct.pack(">I", zlib.crc32(t + d) & 0xFFFFFFFF)

    head = struct.pack(">IIBBBBB", len(rows[0]), len(rows), 8, 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", head) + chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b"")


def make(out, lat0, lon0, alt0, e, n):
    o = (lat0, lon0, alt0)
    lat, lon, _ = enu_to_geodetic(o, e, n)
    fx, fy = merc(lat, lon, ZOOM)
    tx, ty = int(fx), int(fy)
    px, py = int((fx - tx) * 256), int((fy - ty) * 256)
    rows = [[CYAN if abs(c - px) <= 4 and abs(r - py) <= 4 else MAGENTA for c in range(256)] for r in range(256)]
    db = sqlite3.connect(out)
    db.executescript("""
        CREATE TABLE metadata (name TEXT, value TEXT);
        CREATE TABLE tiles (zoom_level INTEGER, tile_column INTEGER, tile_row INTEGER, tile_data BLOB);
        CREATE UNIQUE INDEX tile_index ON tiles (zoom_level, tile_column, tile_row);
    """)
    north, west = unmerc(tx, ty, ZOOM)
    south, east = unmerc(tx + 1, ty + 1, ZOOM)
    meta = {"name": "basemap test", "format": "png", "minzoom": str(ZOOM), "maxzoom": str(ZOOM),
            "bounds": f"{west},{south},{east},{north}", "attribution": "test tile, not a map",
            "type": "baselayer", "version": "1"}
    db.executemany("INSERT INTO metadata VALUES (?, ?)", meta.items())
    # MBTiles rows are TMS: counted from the south edge.
    db.execute("INSERT INTO tiles VALUES (?, ?, ?, ?)", (ZOOM, tx, 2 ** ZOOM - 1 - ty, png(rows)))
    db.commit()
    db.close()
    centre = geodetic_to_enu(o, *unmerc(tx + 0.5, ty + 0.5, ZOOM))
    # 5 m north-west of the tile's north-west corner: no tile there.
    nw = geodetic_to_enu(o, north, west)
    block_px = ((px - 128) ** 2 + (py - 128) ** 2) ** 0.5
    print(json.dumps({"lat": lat, "lon": lon, "e": e, "n": n, "z": ZOOM, "x": tx, "y": ty,
                      "centre": centre[:2], "outside": [nw[0] - 5, nw[1] + 5],
                      "block_to_centre_px": block_px}))


def refs(lat, lon):
    import mgrs
    import utm
    ue, un, zone, letter = utm.from_latlon(lat, lon)
    print(json.dumps({"mgrs": mgrs.MGRS().toMGRS(lat, lon, MGRSPrecision=5), "utm": [ue, un, zone, letter]}))


if __name__ == "__main__":
    if sys.argv[1] == "make":
        make(sys.argv[2], *map(float, sys.argv[3:8]))
    elif sys.argv[1] == "refs":
        refs(float(sys.argv[2]), float(sys.argv[3]))
    else:
        sys.exit(f"unknown command {sys.argv[1]!r}")
