"""Layer 11, the orchestration above the core: run.yaml (:mod:`.config`), loading a run from its files
(:mod:`.loader`), one solve from files to outputs (:mod:`.pipeline`, :mod:`.outputs`), campaigns
(:mod:`.campaign`), run-against-run comparison (:mod:`.compare`), worker processes (:mod:`.parallel`) and
training days (:mod:`.day`). The command line (:mod:`skinav_graph.cli`) is a thin layer above it.
"""
