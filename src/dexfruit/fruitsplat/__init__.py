"""FruitSplat: a webcam video of a fruit -> a 3D Gaussian splat with fruit and bruise
probabilities per Gaussian -> the bruised share of the fruit, before vs after handling.

The pipeline, one module per stage (the `fruitsplat` command runs them in order):

    frames.py      video or image folder -> sharp, evenly spaced frames
    sfm.py         pycolmap structure-from-motion -> cameras (or a known transforms.json)
    cameras.py     the nerfstudio transforms.json convention, read and written
    masks.py       2D fruit and bruise masks: colour defaults, YOLO, SAM 2 (pluggable)
    bruise_model.py  train an ultralytics YOLO segmentation model on labelled images
    rasterize/     Gaussian rasterization: our CPU kernel, gsplat on CUDA, a dense reference
    splat.py       the Gaussian parameters (the one container every stage passes around)
    render.py      colour + fruit + bruise channels of a splat from one camera
    train.py       fit a splat to frames + masks (colour L1/D-SSIM + mask BCE)
    evaluate.py    PSNR and mask IoU of rendered views
    ply.py         standard 3DGS PLY export with `fruit` and `bruise` properties
    analysis.py    bruise % (count-based, as the paper; and weighted by shown area)
    report.py      run pages and the before/after comparison, JSON + HTML
    pipeline.py    `fruitsplat run`: all of the above in order; cli.py: the command

It depends on nothing in `dexfruit.sim`: a user with a camera and a fruit needs no simulator.
"""

from dexfruit import use_passive_openmp_waiting

# Before any fruitsplat module imports torch: the numba rasterizer needs the cores.
use_passive_openmp_waiting()
