"""PLY goldens (tests/golden/ply/): small meshes and point clouds written by `plyfile` (the
reference Python PLY library) in every encoding, and what it reads back from them.

    .venv/bin/python tools/make_goldens.py ply

The geometry is generated here (no shared data is copied): a UV sphere of 10 x 8 vertices
whose rings are quads and whose caps are triangle fans, so faces have 3 and 4 corners.
- sphere_{ascii,le,be}.ply (the big-endian one re-encoded here, see `write_big_endian`):
  x y z as float, normals, s t, uchar colours and a float
  `quality`, a vertex-level list property; an `edge` element before the faces and a
  `material` element after them (both to be read past); indices as `int` with a `uchar`
  count.
- sphere_f64_u32.ply (binary little-endian): double coordinates, `uint` indices with an
  `int` count, faces declared before the vertices.
- meshlab_texcoord.ply (ASCII): per-corner `texcoord` lists and `comment TextureFile
  checker.png`, the 4x4 PNG texture beside it.
- cloud.ply (binary big-endian): a point cloud of 300 vertices (doubles, no faces), as
  PoseFromShape's `compressed.ply`.

golden.json, per file: every vertex's x, y, z (as float32, what the engine keeps), the faces
as read (index lists), whether the file has faces, and for the texcoord file the per-corner
UVs.
"""
import json
import os

import numpy as np


def sphere(nu=10, nv=8):
    """Vertices, normals, uvs and faces of a UV sphere (quads between rings, fans at caps)."""
    verts, uvs = [], []
    verts.append((0.0, 0.0, 1.0))
    uvs.append((0.5, 1.0))
    for j in range(1, nv - 1):
        th = np.pi * j / (nv - 1)
        for i in range(nu):
            ph = 2 * np.pi * i / nu
            verts.append((np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)))
            uvs.append((i / nu, 1 - j / (nv - 1)))
    verts.append((0.0, 0.0, -1.0))
    uvs.append((0.5, 0.0))
    verts = np.array(verts) * 0.75 + np.array([0.1, -0.2, 0.3])
    normals = (verts - np.array([0.1, -0.2, 0.3])) / 0.75
    ring = lambda j, i: 1 + (j - 1) * nu + (i % nu)
    faces = []
    for i in range(nu):
        faces.append([0, ring(1, i), ring(1, i + 1)])
    for j in range(1, nv - 2):
        for i in range(nu):
            faces.append([ring(j, i), ring(j + 1, i), ring(j + 1, i + 1), ring(j, i + 1)])
    last = len(verts) - 1
    for i in range(nu):
        faces.append([last, ring(nv - 2, i + 1), ring(nv - 2, i)])
    return verts, normals, np.array(uvs), faces


def write_big_endian(ply, path):
    """`ply` (a plyfile.PlyData) as binary big-endian: its header, then every record's
    properties in order, each value as its declared type."""
    head = ply.header.replace("binary_little_endian", "binary_big_endian")
    out = bytearray(head.encode("ascii") + b"\n")
    for el in ply.elements:
        props = el.properties
        for row in el.data:
            for k, prop in enumerate(props):
                val = row[k]
                if hasattr(prop, "len_dtype"):
                    out += np.array(len(val), dtype=">" + prop.len_dtype).tobytes()
                    out += np.asarray(val, dtype=">" + prop.val_dtype).tobytes()
                else:
                    out += np.array(val, dtype=">" + prop.val_dtype).tobytes()
    with open(path, "wb") as fh:
        fh.write(out)


def make(outdir):
    from PIL import Image
    from plyfile import PlyData, PlyElement

    d = os.path.join(outdir, "ply")
    os.makedirs(d, exist_ok=True)
    verts, normals, uvs, faces = sphere()
    n = len(verts)
    rng = np.random.default_rng(7)

    vt = [("x", "f4"), ("y", "f4"), ("z", "f4"), ("nx", "f4"), ("ny", "f4"), ("nz", "f4"),
          ("s", "f4"), ("t", "f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1"),
          ("quality", "f4"), ("tags", "O")]
    v = np.empty(n, dtype=vt)
    for k, c in enumerate("xyz"):
        v[c] = verts[:, k]
        v["n" + c] = normals[:, k]
    v["s"], v["t"] = uvs[:, 0], uvs[:, 1]
    col = rng.integers(0, 256, size=(n, 3))
    v["red"], v["green"], v["blue"] = col[:, 0], col[:, 1], col[:, 2]
    v["quality"] = rng.random(n)
    v["tags"] = [np.arange(i % 3, dtype="i2") for i in range(n)]
    f = np.empty(len(faces), dtype=[("vertex_indices", "O"), ("flags", "i2")])
    f["vertex_indices"] = [np.array(q, dtype="i4") for q in faces]
    f["flags"] = np.arange(len(faces)) % 5
    e = np.array([(0, 1, 9.5), (1, 2, -3.25)], dtype=[("vertex1", "i4"), ("vertex2", "i4"), ("w", "f8")])
    m = np.array([(0.5, 200), (0.25, 7)], dtype=[("ambient", "f4"), ("power", "u2")])
    els = [
        PlyElement.describe(v, "vertex", len_types={"tags": "u1"}, val_types={"tags": "i2"}),
        PlyElement.describe(e, "edge"),
        PlyElement.describe(f, "face", len_types={"vertex_indices": "u1"}, val_types={"vertex_indices": "i4"}),
        PlyElement.describe(m, "material"),
    ]
    for name, text in [("ascii", True), ("le", False)]:
        PlyData(els, text=text, byte_order="<", comments=["twinchange PLY golden"]).write(
            os.path.join(d, f"sphere_{name}.ply"))
    # plyfile 1.1.5 writes a big-endian file's elements with list properties in native
    # (little-endian) order (its own reader then gets garbage), so the big-endian sphere is
    # the little-endian one re-encoded field by field from plyfile's reading of it.
    write_big_endian(PlyData.read(os.path.join(d, "sphere_le.ply")), os.path.join(d, "sphere_be.ply"))

    v64 = np.empty(n, dtype=[("x", "f8"), ("y", "f8"), ("z", "f8")])
    for k, c in enumerate("xyz"):
        v64[c] = verts[:, k] + 1e-9 * (k + 1)
    f32 = np.empty(len(faces), dtype=[("vertex_index", "O")])
    f32["vertex_index"] = [np.array(q, dtype="u4") for q in faces]
    PlyData([
        PlyElement.describe(f32, "face", len_types={"vertex_index": "i4"}, val_types={"vertex_index": "u4"}),
        PlyElement.describe(v64, "vertex"),
    ], text=False, byte_order="<").write(os.path.join(d, "sphere_f64_u32.ply"))

    # MeshLab's textured export: per-corner UVs on the faces, the texture named in a comment.
    tri = [q for q in faces if len(q) == 3]
    ft = np.empty(len(tri), dtype=[("vertex_indices", "O"), ("texcoord", "O")])
    ft["vertex_indices"] = [np.array(q, dtype="i4") for q in tri]
    ft["texcoord"] = [np.array([c for k in q for c in uvs[k] * 0.5 + 0.25], dtype="f4") for q in tri]
    vx = np.empty(n, dtype=[("x", "f4"), ("y", "f4"), ("z", "f4")])
    for k, c in enumerate("xyz"):
        vx[c] = verts[:, k]
    PlyData([
        PlyElement.describe(vx, "vertex"),
        PlyElement.describe(ft, "face", len_types={"vertex_indices": "u1", "texcoord": "u1"},
                            val_types={"vertex_indices": "i4", "texcoord": "f4"}),
    ], text=True, comments=["TextureFile checker.png"]).write(os.path.join(d, "meshlab_texcoord.ply"))
    tex = np.zeros((4, 4, 3), dtype=np.uint8)
    tex[::2, ::2] = (230, 40, 40)
    tex[1::2, 1::2] = (40, 40, 230)
    Image.fromarray(tex).save(os.path.join(d, "checker.png"))

    pts = rng.normal(size=(300, 3)) * np.array([1.0, 0.5, 2.0])
    vc = np.empty(300, dtype=[("x", "f8"), ("y", "f8"), ("z", "f8")])
    for k, c in enumerate("xyz"):
        vc[c] = pts[:, k]
    PlyData([PlyElement.describe(vc, "vertex")], text=False, byte_order=">").write(
        os.path.join(d, "cloud.ply"))

    gold = {}
    for name in sorted(os.listdir(d)):
        if not name.endswith(".ply"):
            continue
        p = PlyData.read(os.path.join(d, name))
        vv = p["vertex"]
        xyz = np.stack([vv["x"], vv["y"], vv["z"]], 1).astype(np.float32)
        g = {"positions": xyz.tolist(), "has_faces": "face" in p}
        if "face" in p:
            fe = p["face"]
            key = "vertex_indices" if "vertex_indices" in fe.data.dtype.names else "vertex_index"
            g["faces"] = [[int(i) for i in q] for q in fe[key]]
            if "texcoord" in fe.data.dtype.names:
                g["texcoord"] = [[float(c) for c in q] for q in fe["texcoord"]]
        gold[name] = g
    with open(os.path.join(d, "golden.json"), "w") as fh:
        json.dump(gold, fh, separators=(",", ":"))
        fh.write("\n")
    print(f"wrote {len(gold)} PLY goldens to {d}")
