# Passed to pytorch_lightning.Trainer (model/train.py) wherever a model is trained.
# auto: a GPU when there is one (else the CPU); cpu, gpu (cuda) or mps to choose.
accelerator: auto
# How many devices (processes) per node train the model. 1 by default, so that the model does not
# depend on how many GPUs the machine has; N (or auto) with strategy ddp for data-parallel
# training, each process on its share of every epoch's batches.
devices: 1
# auto (one process), or ddp: Lightning runs the command once more per extra device (on CPU over
# gloo: make repro OVERRIDES="trainer.devices=2 trainer.strategy=ddp"); rank zero alone tracks
# and writes (mlfst.model.distributed, mlfst.model.train.rank_worker)
strategy: auto
# Under DDP, BatchNorm statistics over every rank's batch, so that all ranks hold the same model
# (else each rank validates with its own running statistics, and the checkpoint has rank zero's)
sync_batchnorm: true
# more than 1: the same command on every node, with NODE_RANK, MASTER_ADDR and MASTER_PORT set
num_nodes: 1
# 32-true, or bf16-mixed (the CPU's AMX / AVX-512 bfloat16, or a GPU's; BENCHMARKS.md has both
# measured on CPU); 16-mixed on a GPU
precision: 32-true
