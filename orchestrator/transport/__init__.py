"""The zenoh transport: components as processes, one round trip per coupled step.

Modules, one concept each:

* :mod:`~orchestrator.transport.wire`: the msgpack envelope (schema version,
  run id, step, time, raw little-endian arrays) and its checks;
* :mod:`~orchestrator.transport.keys`: key expressions, namespaced by run id;
* :mod:`~orchestrator.transport.session`: zenoh settings (loopback peer
  default, endpoints, router, TLS, access control, lease);
* :mod:`~orchestrator.transport.codec`: descriptions and errors as plain data;
* :mod:`~orchestrator.transport.host`: the component side (a process serving
  one component or ensemble);
* :mod:`~orchestrator.transport.remote`: the orchestrator side of one
  component (control calls, liveliness);
* :mod:`~orchestrator.transport.launch`: spawned processes tied to the run;
* :mod:`~orchestrator.transport.distributed`: the cluster of a run, the
  streamed loose scheme and :func:`run_distributed`;
* :mod:`~orchestrator.transport.ensemble`: several cases in lock-step.
* :mod:`~orchestrator.transport.router`: ``panel-cosim router``, a zenoh
  router from the Python package.

The protocol is specified in ``docs/protocol.md``; multi-host setups in
``docs/distributed.md``.
"""
