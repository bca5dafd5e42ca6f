rule capture:
    input:
        code=sources("capture.py", "camera.py", "geometry.py", "rig", "sim"),
    output:
        frames=f"{ROOT}/capture/{{session}}/frames.csv",
        camera=f"{ROOT}/capture/{{session}}/camera.json",
        rig=f"{ROOT}/capture/{{session}}/rig.json",
    log:
        f"{ROOT}/logs/capture.{{session}}.log",
    benchmark:
        f"{ROOT}/benchmarks/capture.{{session}}.tsv"
    params:
        out=lambda wc, output: Path(output.frames).parent,
        config=config_hash("seed", "rig", "cap", "capture", "calibration.checkerboard"),
        cmd=stage("capture"),
    conda:
        CONDA_ENV
    threads: 2
    resources:
        mem_mb=3000,
        runtime=240,
    shell:
        "{params.cmd} session={wildcards.session} out_dir={params.out} > {log} 2>&1"
