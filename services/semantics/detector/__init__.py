"""The pest detector (issue 25): ``camera/rgbd`` in, ``semantics/detections`` and the fused
``semantics/pests`` out. The core (``blob``, ``model``, ``fusion``) imports no Zenoh; only
``node.py`` talks to the bus. See docs/detector.md."""
