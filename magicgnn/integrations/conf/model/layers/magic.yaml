# MAGIC's communication stack as a BenchMARL model (magicgnn.integrations.benchmarl.MagicConfig).
# Defaults close to the paper (Niu, Paleja and Gombolay, AAMAS 2021): hidden 128, two rounds of
# GAT (4 heads x 32, then 1 head), each round's graph learned by a scheduler, directed graphs.
# The fields are magicgnn.nn.magic_options.MagicCommOptions' and, at the end, BenchMARL's topology
# ones; tests/integrations/test_magic_options.py checks that they and their defaults agree.
name: magic

hidden_size: 128
recurrent: False
rounds: 2
gat_hidden_size: 32
heads: [4, 1]
graphs: [learned, learned]
scheduler_encoder: True
scheduler_encoder_channels: 32
scheduler_encoder_heads: 8
directed: True
self_loops: keep
tau: 1.0
attention: gat
adjacency_grad: eq8  # or reference: the original code's gradient of the adjacency
# a communication budget (not in the paper): lambda times the mean edge probability; with a
# target_density, lambda adapts by dual ascent (null: a fixed comm_cost, 0 = no budget)
comm_cost: 0.0
target_density: null
comm_cost_lr: 0.05
density_control: lambda  # or offset: the schedulers' edge offset holds the target, no loss term
# who may talk to whom, with the meaning of BenchMARL's GnnConfig: full (every pair), empty (no
# pair of distinct agents) or from_pos (within edge_radius of each other, from the input key
# position_key, rebuilt at every step); the schedulers then choose among those pairs
topology: full
edge_radius: null
position_key: null
exclude_pos_from_node_features: False
