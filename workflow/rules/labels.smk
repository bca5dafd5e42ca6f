rule annotate:
    input:
        frames=f"{ROOT}/capture/train/frames.csv",
        code=sources("annotate.py", "labels.py", "sim/annotator.py"),
    output:
        f"{ROOT}/annotations/reference.json",
    log:
        f"{ROOT}/logs/annotate.log",
    benchmark:
        f"{ROOT}/benchmarks/annotate.tsv"
    params:
        capture=lambda wc, input: Path(input.frames).parent,
        out=lambda wc, output: Path(output[0]).parent,
        config=config_hash("seed", "cap", "labels"),
        cmd=stage("annotate"),
    conda:
        CONDA_ENV
    resources:
        mem_mb=1000,
        runtime=10,
    shell:
        "{params.cmd} labels.reference_capture_dir={params.capture} out_dir={params.out} > {log} 2>&1"


rule manual:
    input:
        frames=f"{ROOT}/capture/test/frames.csv",
        code=sources("manual.py", "labels.py", "sim/annotator.py"),
    output:
        f"{ROOT}/annotations/manual.csv",
    log:
        f"{ROOT}/logs/manual.log",
    benchmark:
        f"{ROOT}/benchmarks/manual.tsv"
    params:
        capture=lambda wc, input: Path(input.frames).parent,
        out=lambda wc, output: Path(output[0]).parent,
        config=config_hash("seed", "cap", "labels"),
        cmd=stage("manual"),
    conda:
        CONDA_ENV
    resources:
        mem_mb=1000,
        runtime=10,
    shell:
        "{params.cmd} labels.manual_capture_dir={params.capture} out_dir={params.out} > {log} 2>&1"


rule labels:
    input:
        frames=f"{ROOT}/capture/{{session}}/frames.csv",
        reference_frames=f"{ROOT}/capture/train/frames.csv",
        handeye=f"{ROOT}/calibration/handeye.json",
        reference=f"{ROOT}/annotations/reference.json",
        code=sources("labels.py"),
    output:
        f"{ROOT}/labels/{{session}}.parquet",
    log:
        f"{ROOT}/logs/labels.{{session}}.log",
    benchmark:
        f"{ROOT}/benchmarks/labels.{{session}}.tsv"
    params:
        capture=lambda wc, input: Path(input.frames).parent,
        reference_capture=lambda wc, input: Path(input.reference_frames).parent,
        out=lambda wc, output: Path(output[0]).parent,
        config=config_hash("labels"),
        cmd=stage("labels"),
    conda:
        CONDA_ENV
    resources:
        mem_mb=2000,
        runtime=60,
    shell:
        "{params.cmd} session={wildcards.session} labels.capture_dir={params.capture}"
        " labels.reference_capture_dir={params.reference_capture} labels.handeye={input.handeye}"
        " labels.reference={input.reference} out_dir={params.out} > {log} 2>&1"


rule label_quality:
    input:
        test=f"{ROOT}/labels/test.parquet",
        manual=f"{ROOT}/annotations/manual.csv",
        frames=f"{ROOT}/capture/test/frames.csv",
        code=sources("label_quality.py", "metrics.py"),
    output:
        report(f"{ROOT}/labels/quality.csv", caption="../report/label_quality.rst", category="Labels"),
    log:
        f"{ROOT}/logs/label_quality.log",
    benchmark:
        f"{ROOT}/benchmarks/label_quality.tsv"
    params:
        capture=lambda wc, input: Path(input.frames).parent,
        out=lambda wc, output: Path(output[0]).parent,
        cmd=stage("label_quality"),
    conda:
        CONDA_ENV
    resources:
        mem_mb=1000,
        runtime=10,
    shell:
        "{params.cmd} labels.manual={input.manual} labels.manual_capture_dir={params.capture}"
        " out_dir={params.out} > {log} 2>&1"
