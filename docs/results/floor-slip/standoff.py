"""Rendered dev scenes: how far the detected bar's points stand off the detected panel plane (the camera's view of
the room behind the bar), against the asset's clearance and bar depth.
Usage: python standoff.py CATEGORY:SEED:NOISE_SEED:PART [...]"""
import sys, numpy as np, warnings
warnings.simplefilter("ignore")
from afford_studio.sim.tasks import render_task_scene
from afford_studio.affordance.pipeline import TransferPipeline
from afford_studio.affordance.geometry import detect_handles
from afford_studio.affordance.static import nearest_handle
from afford_studio.assets.cache import get_asset
pipe = TransferPipeline()
for arg in sys.argv[1:]:
    cat, seed, ns, part = arg.split(":")
    ts = render_task_scene("OpenDoor", cat, int(seed), level="easy", noise_seed=int(ns), part=part)
    sc = ts.scene
    mask = pipe.segmenter(sc)
    pts = sc.point_cloud(mask)
    handles = detect_handles(pts, sc.cam_to_world[:3, 3])
    h = nearest_handle(handles, ts.contact, 0.1)
    d = np.abs(h.plane.height(h.points))
    ann = get_asset(cat, int(seed)).parts[part]
    print(cat, seed, "bar front face off the panel plane: p50 %.3f p90 %.3f max %.3f" % tuple(np.percentile(d, [50, 90, 100])),
          "| truth: clearance %.3f, bar depth %.3f" % (ann.clearance, ann.handle.size[2]))
