"""Where fused poses go: streams for applications and files (``docs/outputs.md``).

* :mod:`.schema`: the JSON pose message (``handfusion.pose/1``) every stream sends.
* :mod:`.osc`: :class:`~.osc.OscPoseSender`, one OSC bundle per tick over UDP (python-osc).
* :mod:`.websocket`: :class:`~.websocket.WebSocketPoseServer`, JSON to every client (websockets).
* :mod:`.files`: CSV (:class:`~.files.CsvPoseWriter`, :func:`~.files.write_csv`, :func:`~.files.read_csv`)
  and BVH (:func:`~.files.write_bvh`, :func:`~.files.read_bvh`).
* :mod:`.base`: the sink protocol (``send(pose)``, ``close()``) and :class:`~.base.Fanout`.

The OSC and WebSocket modules need the ``stream`` extra; nothing here is imported by ``import handfusion``.
"""
