# The paper's architecture (section III).
lstm1: 256
lstm2: 128
head_hidden: 64
# time_distributed: the paper's head over the trunk's last HS steps (needs hs <= ws);
# flat: one Linear from the last trunk step to all HS steps (works for any hs).
traj_head: time_distributed
dropout: 0.0
