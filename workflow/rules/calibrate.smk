rule calibrate:
    input:
        frames=f"{ROOT}/capture/calib/frames.csv",
        camera=f"{ROOT}/capture/calib/camera.json",
        code=sources("calibrate.py", "calibration", "camera.py", "geometry.py"),
    output:
        handeye=f"{ROOT}/calibration/handeye.json",
        report=report(f"{ROOT}/calibration/report.csv", caption="../report/calibration.rst", category="Calibration"),
        detections=f"{ROOT}/calibration/detections.csv",
    log:
        f"{ROOT}/logs/calibrate.log",
    benchmark:
        f"{ROOT}/benchmarks/calibrate.tsv"
    params:
        capture=lambda wc, input: Path(input.frames).parent,
        out=lambda wc, output: Path(output.handeye).parent,
        config=config_hash("seed", "calibration"),
        cmd=stage("calibrate"),
    conda:
        CONDA_ENV
    threads: 1
    resources:
        mem_mb=2000,
        runtime=30,
    shell:
        "{params.cmd} calibration.capture_dir={params.capture} out_dir={params.out} > {log} 2>&1"
