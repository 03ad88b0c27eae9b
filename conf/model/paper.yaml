# The paper's architecture (section III), kept exact: LSTM(256) -> LSTM(128) trunk, a BatchNorm
# state head and a time-distributed trajectory head. That head decodes future step k from the
# one-way trunk's state after input step WS - HS + k: with WS = HS = 30 the 1-s forecast has not
# seen the window's last 2 s (README, "The two networks").
arch: paper
lstm1: 256
lstm2: 128
head_hidden: 64
# time_distributed: the paper's head over the trunk's last HS steps (needs hs <= ws);
# flat: one Linear from the last trunk step to all HS steps (works for any hs).
traj_head: time_distributed
dropout: 0.0
