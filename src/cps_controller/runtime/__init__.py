"""The real-time shell: clocks, the cyclic executor, timing statistics, RT set-up, the service.

- :mod:`.clock`: ``MonotonicClock`` (sleep then spin to integer-ns deadlines) and
  ``SimulatedClock`` (tests: never sleeps, stalls injectable).
- :mod:`.executor`: ``CyclicExecutor``: absolute deadlines, overruns counted and re-aligned,
  consecutive overruns -> ``FaultFlag.RUNTIME_FAULT``.
- :mod:`.stats`: ``CycleStats``, a fixed-size ring of per-cycle timings, and summaries.
- :mod:`.rtsetup`: SCHED_FIFO, affinity, mlockall, timer slack, cpu_dma_latency, gc pause.
- :mod:`.service`: ``ControllerService``: drain, decode, step, encode, send; bus recovery;
  zero currents on stop.
- :mod:`.build`: ``build_service(cfg)``: the cycle's parts plus the executor, the service
  timing and the bus, validated before the first cycle.
"""
