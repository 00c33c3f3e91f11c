"""`swarmlight bench`: the paper's Table I beside its own pipeline, scaling with the swarm, the bus, the link.
One module a section: table1, scaling, busbench, link; paper_pipeline is the paper's loop; common the rest."""
