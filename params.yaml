# Every knob of the pipeline, grouped by stage. A value written as {quick: A, paper: B} depends on
# the profile (a study entry where it has one, else study takes the quick value); everything else
# holds for all profiles.
#   quick  (default): the whole paper on the built-in synthetic world, one seed, on a 2-core CPU in
#                     about 20 minutes: it cannot rank methods (one seed has no spread).
#   study           : quick's world and settings, 3 seeds, 6 epochs, within the 120 minutes on 2 cores from a
#                     `make run` workspace (`make study`: it sets train.seeds too); the learning curves'
#                     4 km training drives do not fit them (README: Learning curves).
#   paper           : the paper's settings (full sequences, full epochs) for a GPU machine.
# No key is named `size` or `nfiles`: DVC 3's run cache leaves keys of those names out of its key
# (dvc/stage/cache.py hashes stages without them), so a change of such a param would restore another
# configuration's outputs (tests/test_config.py).
# Switch by editing dataset / train_dataset / profile (and `build`, which names what to write) here and
# running `dvc repro` (README: Profiles and datasets).
dataset: synthetic        # the dataset flow, prediction and evaluation run on (a key of `datasets`)
train_dataset: synthetic  # the dataset the networks train on (kitti-mini: synthetic, a sim-to-real transfer)
profile: quick            # quick | study | paper

build:                    # the graph's shape: dvc.yaml's matrices read these lists as written (DVC cannot
                          # resolve profile values); `lsvo params` stops with the lists to write if they fall short
  datasets: [synthetic]   # got, prepared and flowed: dataset, train_dataset, and synthetic while flownet.weights
                          # is pretrain (kitti-mini: [synthetic, kitti-mini]; kitti, paper profile: [kitti])
  flownet_pretraining: [synthetic]   # the world FlowNet pretrains on while flownet.weights is pretrain; [] for import

datasets:
  synthetic:
    source: synthetic     # rendered by `lsvo synth`
    sequences: ["00", "01", "02", "03", "04", "05", "06", "07", "08", "09", "10"]
    train: ["00", "01", "02", "03", "04", "05", "06"]
    validation: ["07"]    # every choice of the default profile is made on it; 08-10 only score the final runs
    test: ["08", "09", "10"]
    resolution: {quick: [150, 47], paper: [300, 94]}   # network input width, height (quick: half the paper's, the CPU budget)
    color: true           # the grey frames replicated to 3 channels, as kitti-mini's
    camera: image_0       # the rendered camera: image_0 grey (KITTI's reference camera, as kitti-mini) or image_2 colour
    layout: kitti
  kitti:
    source: download      # or a folder holding a local KITTI odometry copy
    sequences: ["00", "01", "02", "03", "04", "05", "06", "07", "08", "09", "10"]
    train: ["00", "01", "02", "03", "04", "05", "06", "07"]
    validation: []        # the paper trains on all of 00-07
    test: ["08", "09", "10"]
    resolution: [300, 94]
    color: true
    camera: image_2
    layout: kitti
  kitti-mini:             # the first 300 frames of KITTI 00 (grey left camera, about 216 m)
    source: ../shared/reference/kitti_mini   # or your own KITTI odometry copy: only its first `frames` frames are taken
    frames: 300
    sequences: ["00"]
    train: []
    validation: []
    test: ["00"]
    resolution: {quick: [150, 47], paper: [300, 94]}   # as the synthetic world: the networks that test on it trained there
    color: true           # grey camera: replicated to 3 channels so synthetic-trained models apply
    camera: image_0
    layout: kitti
  malaga:
    source: download      # or a folder holding the Malaga 2013 urban extracts
    poses: data/raw/malaga-poses   # KITTI-format trajectories NN.txt per extract (user supplied)
    sequences: ["01", "02", "03", "04", "06", "07", "08", "09", "10", "11"]
    train: ["01", "04", "06", "07", "08", "10", "11"]
    validation: []
    test: ["02", "03", "09"]
    resolution: [224, 170]
    color: true
    camera: left
    layout: malaga

synth:
  frames: {quick: 200, paper: 400}        # per sequence, unless sequence_frames names it
  sequence_frames:        # validation 07 745 m (249 segments); test 08 / 09 / 10: quick 250 / 1086 / 469 m (706 segments,
    "07": 800             # every length 100..800 m; 2,100 frames: the 20-minute budget), study 443 / 1146 / 782 m (1,064)
    "08": {quick: 400, study: 800, paper: 1600}
    "09": {quick: 1200, study: 1300, paper: 1600}
    "10": {quick: 500, study: 800, paper: 1600}
  width: {quick: 372, paper: 620}    # native render size: quick 30% of KITTI's 1241x376 (2.5x the 150 px network input,
  height: {quick: 113, paper: 188}   # blur radius 3 = 10 x 372 / 1241 exactly); paper half of KITTI's
  seed: 0
  workers: 2
  balance_turns: true     # render some training drives with their turns mirrored (not their images: traffic stays on
                          # the right) so the training turns cancel (quick 00-06: +259 deg net otherwise)

blur:
  radius: 10              # the paper's: kernel (2r+1)^2, sigma 0.3 (r - 1) + 0.8 (OpenCV's rule), at KITTI's width
  reference_width: 1241   # the native width the radius is defined at; each dataset's scales with its width (synthetic quick 372 px: 3, paper 620 px: 5)
  at: native              # native (before resizing, the paper) | resized

flow:
  methods: [bf]           # classic flows stored for every variant: bf, and dis / farneback for analysts
  chunk: 64               # pairs per Zarr chunk
  dtype: int16            # int16 (fixed point, 0.01 px, Blosc lz4: 3.7x smaller) | float16
  scheduler: null         # null = local threads; "processes"; or a Dask scheduler address tcp://host:port
  bf:
    preset: {quick: pipeline, paper: opencv}   # pipeline (ours, measured: brox.PIPELINE_PRESET) | opencv (OpenCV's CUDA values)
    batch_size: 32
  dis:
    preset: medium        # ultrafast | fast | medium (OpenCV's DIS presets)
  flownet:
    checkpoint: data/models/flownet/flownet.pt
    batch_size: 16
    input_hw: {quick: [64, 192], paper: [128, 384]}   # network input (H, W); flow comes back at the dataset resolution

flownet:                  # the FlowNet weights of flow.flownet.checkpoint
  weights: {quick: pretrain, paper: import}   # pretrain: on the synthetic world (below) | import: the public FlowNetS (`lsvo flownet import`)
  variant: S              # S | C
  width: {quick: 0.25, paper: 1.0}  # channel multiplier: the quick profile trains a narrow FlowNetS on CPU
  steps: {quick: 600, study: 1200, paper: 300000}   # quick: the 20-minute budget (validation 07 EPE 1.390 px d1 against 1.130 at 1200, 74 s less)
  batch_size: 8
  lr: {quick: 0.001, paper: 0.0001}
  lr_schedule: {quick: cosine, paper: constant}   # constant | cosine (decays to 0 over the steps)
  input_hw: {quick: [64, 192], paper: [128, 384]}   # training size (H, W), multiples of 64: the inference size
  driving_fraction: {quick: 1.0, paper: 0.75}  # share of pairs from the driving world (the rest FlyingChairs-like)
  driving_pairs: {quick: 600, paper: 5000}    # pool of driving-world pairs with exact flow
  chairs_pairs: {quick: 300, paper: null}     # fixed pool of chairs pairs (null: a new pair per sample)
  seed: 0

train:
  flows: [bf, flownet]    # flow stores the networks train on: one report column per flow x arch
  archs: [stvo, lsvo]
  seeds: [0]              # one training run per seed (a DVC matrix axis); the report gives mean +- std (study: [0, 1, 2])
  encoding:               # per flow: raw (u, v) | color (the colour wheel, 3 channels; the paper's BF networks)
    bf: {quick: raw, paper: color}
    flownet: raw
    dis: raw
    farneback: raw
  flow_scale: 0.00392156862745098   # raw input = flow * scale: the published code's 1/255 (validation 07 preferred it to 0.1)
  color_max_norm: 32.0    # colour encoding: flow magnitude (px) at full saturation
  rotation: euler         # euler | quaternion
  buffer_chunks: null     # stored chunks shuffled together (the loader's window); null: the whole training set
                          # (validation 07, both networks, 2 seeds: half the t of a 4-chunk window; README)
  precision: auto         # auto (float16 on CUDA, bfloat16 on a CPU with native bf16, else float32) | float32 | bfloat16 | float16
  network: {quick: ours, paper: published}   # published: the Keras models' activations, init, no pose standardisation
  mirror:                 # per flow: mirror half the training pairs left-right (flow and motion; not in the paper).
    bf: false             # off: mirrored BF pairs make the networks lean left on validation 07's straights
                          # (ST-VO, 5 seeds: t 23.54 ± 2.99 % on, 16.06 ± 2.67 off; README)
    flownet: {quick: true, paper: false}   # on: validation 07 ahead for both FlowNet-flow networks (ST-VO,
                          # 5 seeds: 30.96 ± 2.56 % on, 42.87 ± 5.34 off; LS-VO, 3 seeds: 28.93 ± 5.86, 44.05 ± 7.47)
    dis: false
    farneback: false
  phases: first           # d3's training pairs: every 3rd frame from frame 0 (first: the paper's d3) | from each of
                          # frames 0, 1, 2 (all: three times the pairs of the same drives)
  checkpoint_seconds: 60  # resume point at most this old after a crash (no stage depends on it: weights don't)
  lsvo:
    epochs: {quick: 2, study: 6, paper: 100}   # quick: the 20-minute CPU budget (150x47, 2-core AVX2 CPU: about 11 s an epoch of d1, ST-VO 2 s)
    batch_size: 32
    lr: 0.001
    lr_schedule: {quick: cosine, paper: constant}   # constant | cosine (per batch, to 0 at the last epoch)
    beta: {quick: 1000, paper: 20}   # rotation weight (the paper: 20); rotations (rad) vary ~70x less than translations (m)
    flow_weight: 1.0      # lambda: total = pose + lambda * flow (validation 07, LS-VO, 2 seeds: 0.1 and 10 within the spread)
    flow_loss: {quick: signed, paper: clipped}   # pixel-wise RMSLE: signed | clipped at 1e-7 (the published code)
    pose_loss: paper      # paper | published
  stvo:
    epochs: {quick: 2, study: 6, paper: 100}   # as many as LS-VO's: both networks see the data equally often
    batch_size: 32
    lr: 0.001
    lr_schedule: {quick: cosine, paper: constant}
    beta: {quick: 1000, paper: 20}
    pose_loss: paper

baseline:                 # the geometric monocular VO reference (pipeline.references.geometric)
  camera_height: 1.65     # metres above the road: the ground-plane scale's prior
  scale: ground           # ground | gt (diagnosis)
  vo:
    max_features: 1000    # GFTT corners
    min_distance: 10
    quality: 0.005
    redetect_below: 600   # re-detect when fewer tracks survive
    klt_window: 15
    klt_levels: 4
    klt_iterations: 20
    fb_threshold: 1.0     # forward-backward KLT check, px
    ransac_threshold: 1.0 # essential-matrix RANSAC, px
    ransac_prob: 0.999
    min_tracks: 30        # 50 / 30 before: 50 failed 06 d2 of the training drives (5 of 99 pairs)
    min_inliers: 20
    max_rotation_deg: 30.0
    static_flow_px: 0.5   # median flow below this: the camera stands still
    max_failed_run: 5     # more consecutive failed pairs: the run fails ("fail" in the tables)
    max_failed_fraction: 0.05
    scale_window: 3       # median of the last road-plane scales
    seed: 0
    ground:               # the road height along the normal of the drive's camera pitch (groundplane)
      min_row: 0.15
      min_parallax_deg: 0.3
      tolerance: 0.1
      min_points: 8       # 15 before: no fit at all on 02 and 03 d2 of the training drives
      min_inlier_fraction: 0.3
      pitch_deg: 1.0      # the prior: KITTI's camera (median vertical / forward step of its ground truth -0.018)
      pitch_warmup: 10    # 3-D plane pitches measured before their median replaces the prior
      pitch_min_points: 25
      max_tilt_deg: 15.0
      iterations: 200

evaluate:
  mode: float64           # float64 | devkit
