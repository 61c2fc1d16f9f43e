"""Closed-loop evaluation: the rollout runner, parallel backends, rerun recordings, tables, spatial maps.

Public entry points (submodules import lazily; heavy dependencies load on first use):

``afford_studio.eval.runner``      ``run_episode(spec, policy, options, transfer=, logger=, progress=, should_stop=,
                                   resources=)``, ``run_episodes``, ``make_specs``, ``episode_task``, ``StepUpdate``,
                                   the loop's pieces ``resolve_affordance``, ``ChunkExecutor``, ``TraceRecorder``
``afford_studio.eval.episode``     ``EpisodeSpec``, ``PolicySource``, ``RunOptions``, ``EpisodeResult``, ``ChunkRecord``
``afford_studio.eval.controllers`` ``PolicyController``, ``PlanController`` (oracle / wrong / hold), ``load_controller``,
                                   ``ControllerCache``
``afford_studio.eval.resources``   ``RolloutResources`` (ScenePool + ControllerCache + TransferCache, ``close()``),
                                   ``process_resources``
``afford_studio.eval.parallel``    ``run_many(fn, items, workers=, backend="serial"|"process"|"ray", address=)``
``afford_studio.eval.rerun_log``   ``RolloutLogger``, ``read_rrd``, ``read_scalars``, ``RerunWebViewer``
``afford_studio.eval.stats``       ``wilson_interval``, ``Rate``, ``PAPER``
``afford_studio.eval.tables``      ``make_cell``, ``suite_markdown``
``afford_studio.eval.spatial``     ``sample_positions``, ``plot_spatial_map``
``afford_studio.eval.commands``    the CLI: ``eval``, ``replay``, ``spatial-map``
``afford_studio.eval.suite``       the CLI ``eval-suite``: ``eval_suite``, ``suite_cells``
"""
