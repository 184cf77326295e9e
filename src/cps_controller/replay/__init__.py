"""Replay of recorded CAN logs: offline re-run, comparison, live playback.

One engine, two ways of reading (the shape of python-can's ``BusABC``, whose public
``recv()`` keeps the checks while each backend overrides ``_recv_internal()``, and of its
``LogReader``, which picks a reader by suffix behind one interface):

* :mod:`~cps_controller.replay.offline`: :class:`OfflineReplay`, the engine. It owns the cycle
  loop - input-port update, snapshot, ``controller.step``, the status rule of
  :mod:`cps_controller.cycle.schedule` - and, per block of cycles, the output stage, the
  invariant checker of the cycle parts and the comparator, always in the same order.
* :mod:`~cps_controller.replay.blocks`: the interface between the engine and a source. A
  :class:`~cps_controller.replay.blocks.CycleSource` turns a log into
  :class:`~cps_controller.replay.blocks.CycleBlock` objects: the cycles to run (origin, grid,
  gaps: the rules are stated there once) and, per position in the block, the input-port update
  due before each cycle and the recorded controller outputs read there (the recorded status
  grid, ``--compare``).
* :mod:`~cps_controller.replay.frame_source`: the per-frame source over any python-can reader
  (:mod:`~cps_controller.replay.sources`); its port updates are frames, which the engine feeds
  through :meth:`~cps_controller.canio.port.InputPort.feed`.
* :mod:`~cps_controller.replay.batch_source`: the batched source over the native BLF reader
  (:mod:`~cps_controller.replay.blf_batch`, :mod:`~cps_controller.replay.blf_objects`); its port
  updates are values checked and decoded over numpy arrays by
  :class:`~cps_controller.canio.batch.BatchFeed` (exactly the receivers' checks), which enter
  the port through its public batch-feed hook (``load``, ``count_checked``); the engine then
  takes the port's normal ``snapshot``. No module outside ``canio/port.py`` touches the port's
  state.
* :mod:`~cps_controller.replay.outputs`: the output stage behind one interface - the batch
  encoder for the contract's own output port (what keeps the batch speed: a block of cycles
  encoded in one numpy pass), or the output port frame by frame for anything else.

Both sources through the one engine give identical results, cycle for cycle
(``tests/test_replay_sources_agree.py``). Around them: :mod:`~cps_controller.replay.build`
(the parts from a configuration, the source by suffix), :mod:`~cps_controller.replay.compare`
(re-run against recorded outputs), :mod:`~cps_controller.replay.writers` (output by suffix),
:mod:`~cps_controller.replay.summary` (the report), :mod:`~cps_controller.replay.playback` (a
log onto a live bus).
"""
