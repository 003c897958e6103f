"""Coverage reports: a JSON manifest and PNG plots drawn from the manifest's numbers (matplotlib, Agg).

Plots (each figure's size and axes placement fixed here, so a reader of the PNG, or a test, can find each
cell's pixel from the manifest alone; see ``LAYOUT``):

- ``transitions.png``: the 32 x 32 transition matrix (row a -> column b) as a heat map;
- ``viewpoints.png``: frames per viewpoint region, third person (left) and egocentric (right): columns
  yaw bins, rows pitch bins (bottom = bin 0), docs/PROTOCOL.md;
- ``angles.png``: per finger dof (5 x 5 panels) the frames per angle bin over its anatomical range;
- ``embedding.png``: 2-D embeddings of the 63-D poses (joints relative to the wrist, mm): in camera axes
  (viewpoint and articulation together) and in the hand frame (articulation only), as the paper's
  figure's right and middle panels. The paper used t-SNE; this is PCA (numpy SVD: deterministic, linear in
  the frames, no extra dependency, and the axes mean something: the first two principal directions,
  their explained variance in the manifest).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.colors import Normalize  # noqa: E402

from bighand_capture.hand.kinematics import hand_frame  # noqa: E402
from bighand_capture.hand.names import FINGER_DOF, FINGERS  # noqa: E402
from bighand_capture.protocol.coverage import ANGLE_BINS, SubjectCoverage, angle_bin_edges  # noqa: E402
from bighand_capture.protocol.poses import PAIRS  # noqa: E402
from bighand_capture.protocol.rebuild import RecordingCoverage  # noqa: E402
from bighand_capture.protocol.viewpoint import EGO_PITCH_EDGES_DEG, EGO_YAW_EDGES_DEG, PITCH_EDGES_DEG, YAW_NAMES  # noqa: E402

MANIFEST_VERSION = 1
CMAP = "viridis"
DPI = 100
#: figure size (inches at DPI) and axes rectangles (figure fractions: left, bottom, width, height)
LAYOUT: dict[str, dict[str, Any]] = {
    "transitions": {"size_in": (8.0, 8.0), "axes": [(0.1, 0.1, 0.75, 0.75)]},
    "viewpoints": {"size_in": (10.0, 5.0), "axes": [(0.11, 0.12, 0.34, 0.72), (0.62, 0.12, 0.34, 0.72)]},
    "angles": {"size_in": (15.0, 12.0), "axes": []},
    "embedding": {"size_in": (13.0, 6.5), "axes": [(0.07, 0.1, 0.4, 0.78), (0.57, 0.1, 0.4, 0.78)]},
}
MAX_EMBEDDING_POINTS = 20000


def build_manifest(coverage: SubjectCoverage, recordings: list[RecordingCoverage]) -> dict[str, Any]:
    """Every number the report shows: the coverage summary, the matrices, per-recording counts."""
    m = coverage.transition_matrix()
    pairs = coverage.pair_counts()
    missing = [list(PAIRS[i]) for i in np.flatnonzero(pairs < coverage.targets.pair_transitions)]
    return {
        "format": "bighand-coverage-report", "format_version": MANIFEST_VERSION,
        "summary": coverage.summary(),
        "transition_matrix": m.tolist(),
        "pair_counts": pairs.tolist(),
        "missing_pairs": missing,
        "regions": coverage.region_frames().tolist(),
        "egocentric_regions": coverage.region_frames(True).tolist(),
        "angle_hist": coverage.angle_hist().tolist(),
        "angle_edges_deg": [angle_bin_edges(k).tolist() for k in range(25)],
        "sessions": {k: {"mode": s.mode, "frames": s.frames, "transitions": int(s.transitions.sum()),
                         "held_frames": s.held_frames, "unannotated": s.unannotated, "too_slow": s.too_slow}
                     for k, s in sorted(coverage.sessions.items())},
        "recordings": [{"session": r.session, "mode": r.mode, "files": [str(p) for p in r.paths],
                        "transitions": [t.to_dict() for t in r.transitions], "held_frame_ranges": r.held_ranges,
                        "problems": r.problems}
                       for r in recordings],
    }


def _figure(name: str) -> Any:
    w, h = LAYOUT[name]["size_in"]
    return plt.figure(figsize=(w, h), dpi=DPI)


def _save(fig: Any, path: Path) -> dict[str, Any]:
    fig.savefig(path, dpi=DPI, metadata={"Software": None})  # no version string: same numbers, same bytes
    plt.close(fig)
    w, h = (int(round(v * DPI)) for v in (fig.get_figwidth(), fig.get_figheight()))
    return {"file": path.name, "width_px": w, "height_px": h}


def plot_transitions(manifest: dict[str, Any], path: Path) -> dict[str, Any]:
    m = np.asarray(manifest["transition_matrix"], dtype=np.float64)
    fig = _figure("transitions")
    ax = fig.add_axes(LAYOUT["transitions"]["axes"][0])
    im = ax.imshow(m, cmap=CMAP, norm=Normalize(0.0, max(1.0, m.max())), interpolation="nearest", aspect="auto",
                   origin="upper")
    ax.set_xlabel("to pose b")
    ax.set_ylabel("from pose a")
    s = manifest["summary"]
    ax.set_title(f"{s['subject']}: transitions a -> b ({s['pairs_done']}/{s['pairs_total']} pairs done)")
    ax.set_xticks(range(0, 32, 4))
    ax.set_yticks(range(0, 32, 4))
    fig.colorbar(im, cax=fig.add_axes((0.88, 0.1, 0.03, 0.75)), label="transitions")
    return _save(fig, path) | {"norm_max": float(max(1.0, m.max())), "cmap": CMAP}


def _grid(regions: list[int]) -> np.ndarray:
    """(4 pitch rows, 4 yaw columns) from the 16 region counts (region = 4 * yaw + pitch)."""
    return np.asarray(regions, dtype=np.float64).reshape(4, 4).T


def plot_viewpoints(manifest: dict[str, Any], path: Path) -> dict[str, Any]:
    fig = _figure("viewpoints")
    grids = [_grid(manifest["regions"]), _grid(manifest["egocentric_regions"])]
    vmax = max(1.0, max(g.max() for g in grids))
    target = manifest["summary"]["targets"]["region_frames"]
    titles = ("third person", "egocentric")
    for k, (rect, g) in enumerate(zip(LAYOUT["viewpoints"]["axes"], grids, strict=True)):
        ax = fig.add_axes(rect)
        ax.imshow(g, cmap=CMAP, norm=Normalize(0.0, vmax), interpolation="nearest", aspect="auto", origin="lower")
        if k == 0:
            ax.set_xticks(range(4), YAW_NAMES)
            ax.set_yticks(range(4), [f"{PITCH_EDGES_DEG[i]:+.0f}..{PITCH_EDGES_DEG[i + 1]:+.0f}" for i in range(4)])
        else:
            ax.set_xticks(range(4), [f"{EGO_YAW_EDGES_DEG[i]:+.0f}..{EGO_YAW_EDGES_DEG[i + 1]:+.0f}" for i in range(4)])
            ax.set_yticks(range(4), [f"{EGO_PITCH_EDGES_DEG[i]:+.1f}..{EGO_PITCH_EDGES_DEG[i + 1]:+.1f}" for i in range(4)])
        ax.set_xlabel("yaw (about the hand's long axis)")
        ax.set_ylabel("pitch deg")
        ax.set_title(f"{titles[k]}: {int(np.sum(g >= target))}/16 regions >= {target} frames")
    return _save(fig, path) | {"norm_max": vmax, "cmap": CMAP}


def plot_angles(manifest: dict[str, Any], path: Path) -> dict[str, Any]:
    hist = np.asarray(manifest["angle_hist"], dtype=np.float64)
    edges = manifest["angle_edges_deg"]
    target = manifest["summary"]["targets"]["angle_bin_frames"]
    fig = _figure("angles")
    axes = fig.subplots(5, 5)
    fig.subplots_adjust(hspace=0.55, wspace=0.3)
    for k in range(25):
        ax = axes[k // 5][k % 5]
        e = np.asarray(edges[k])
        ax.bar(e[:-1], hist[k], width=np.diff(e), align="edge", color="tab:blue", edgecolor="white")
        ax.axhline(target, color="tab:red", lw=0.8)
        ax.set_xlim(e[0], e[-1])  # the anatomical limits
        ax.set_title(f"{FINGERS[k // 5]} {FINGER_DOF[k % 5].replace('_', ' ')}", fontsize=8)
        ax.tick_params(labelsize=6)
    fig.suptitle(f"{manifest['summary']['subject']}: frames per angle bin ({ANGLE_BINS} bins over the anatomical "
                 f"range, red: target)")
    return _save(fig, path)


def embed(x63: np.ndarray) -> tuple[np.ndarray, list[float]]:
    """PCA of (N, 63) poses -> (N, 2) points and the two explained-variance ratios."""
    x = np.asarray(x63, dtype=np.float64).reshape(len(x63), 63)
    x = x[np.all(np.isfinite(x), axis=1)]
    if len(x) < 3:
        return np.zeros((0, 2)), [0.0, 0.0]
    xc = x - x.mean(axis=0)
    _, s, vt = np.linalg.svd(xc, full_matrices=False)
    var = s**2
    return xc @ vt[:2].T, [float(v) for v in var[:2] / var.sum()]


def pose_views(joints_mm: np.ndarray, mirror: float) -> tuple[np.ndarray, np.ndarray]:
    """(N, 63) wrist-relative joints in camera axes (viewpoint + articulation, the paper's 'combined'
    embedding) and in the hand frame (articulation only)."""
    j = np.asarray(joints_mm, dtype=np.float64).reshape(-1, 21, 3)
    rel = j - j[:, :1]
    h = hand_frame(j[:, 0], j[:, 2], j[:, 3], j[:, 5], mirror)  # (N, 3, 3) columns = hand axes
    local = np.einsum("nji,nkj->nki", h, rel)  # H^T (x - wrist)
    return rel.reshape(-1, 63), local.reshape(-1, 63)


def plot_embedding(manifest: dict[str, Any], views: tuple[np.ndarray, np.ndarray], path: Path) -> dict[str, Any]:
    """Two embeddings of (a deterministic stride subsample of) the poses; their numbers go into the manifest."""
    combined, articulation = views
    step = max(1, len(combined) // MAX_EMBEDDING_POINTS)
    fig = _figure("embedding")
    info: dict[str, Any] = {"stride": step}
    for k, (name, x) in enumerate((("viewpoint_and_articulation", combined), ("articulation", articulation))):
        pts, ratio = embed(x[::step])
        ax = fig.add_axes(LAYOUT["embedding"]["axes"][k])
        ax.scatter(pts[:, 0], pts[:, 1], s=1, alpha=0.4, color="tab:blue")
        ax.set_xlabel(f"PC1 mm ({100 * ratio[0]:.0f} % of the variance)")
        ax.set_ylabel(f"PC2 mm ({100 * ratio[1]:.0f} % of the variance)")
        ax.set_title("wrist-relative, camera axes (view + articulation)" if k == 0 else "in the hand frame (articulation)",
                     fontsize=10)
        info[name] = {"points": int(len(pts)), "explained_variance": ratio}
    fig.suptitle(f"{manifest['summary']['subject']}: 63-D poses, PCA")
    return _save(fig, path) | info


def write_report(coverage: SubjectCoverage, recordings: list[RecordingCoverage], out_dir: Path) -> dict[str, Any]:
    """Manifest + the four plots into ``out_dir``; returns the manifest (also written as manifest.json)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    manifest = build_manifest(coverage, recordings)
    parts = [pose_views(r.joints_camera_mm, r.mirror) for r in recordings if len(r.joints_camera_mm)]
    views = (np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])) if parts else \
        (np.zeros((0, 63)), np.zeros((0, 63)))
    manifest["plots"] = {
        "transitions": plot_transitions(manifest, out_dir / "transitions.png"),
        "viewpoints": plot_viewpoints(manifest, out_dir / "viewpoints.png"),
        "angles": plot_angles(manifest, out_dir / "angles.png"),
        "embedding": plot_embedding(manifest, views, out_dir / "embedding.png"),
    }
    manifest["layout"] = {k: {"size_in": list(v["size_in"]), "axes": [list(a) for a in v["axes"]], "dpi": DPI}
                          for k, v in LAYOUT.items()}
    (out_dir / "manifest.json").write_text(json.dumps(manifest, indent=1))
    return manifest
