rule calibrate:
    input:
        frames=L.capture("calib").frames_csv,
        camera=L.capture("calib").camera_json,
        code=stage_code("calibrate"),
    output:
        handeye=L.calibration.handeye,
        report=report(L.calibration.report, caption="../report/calibration.rst", category="Calibration"),
        detections=L.calibration.detections,
    log:
        L.log("calibrate"),
    benchmark:
        L.benchmark("calibrate")
    params:
        capture=lambda wc, input: study_path(Path(input.frames).parent),
        out=lambda wc, output: study_path(Path(output.handeye).parent),
        config=job_config("calibrate"),
        cmd=stage("calibrate"),
    conda:
        CONDA_ENV
    threads: 1
    resources:
        mem_mb=2000,
        runtime=30,
    shell:
        "{params.cmd} calibration.capture_dir={params.capture} out_dir={params.out} > {log} 2>&1"
