rule dataset:
    input:
        frames=f"{ROOT}/capture/{{session}}/frames.csv",
        labels=f"{ROOT}/labels/{{session}}.parquet",
        train_labels=f"{ROOT}/labels/train.parquet",
        code=sources("dataset.py", "camera.py"),
    output:
        meta=f"{ROOT}/dataset/{{session}}/meta.json",
    log:
        f"{ROOT}/logs/dataset.{{session}}.log",
    benchmark:
        f"{ROOT}/benchmarks/dataset.{{session}}.tsv"
    params:
        capture=lambda wc, input: Path(input.frames).parent,
        out=lambda wc, output: Path(output.meta).parent,
        config=config_hash("dataset", "cap"),
        cmd=stage("dataset"),
    conda:
        CONDA_ENV
    resources:
        mem_mb=4000,
        runtime=60,
    shell:
        "{params.cmd} session={wildcards.session} dataset.capture_dir={params.capture}"
        " dataset.labels={input.labels} dataset.train_labels={input.train_labels}"
        " out_dir={params.out} > {log} 2>&1"


rule train:
    input:
        dataset=f"{ROOT}/dataset/train/meta.json",
        code=sources("train.py", "dataset.py"),
    output:
        model=f"{ROOT}/runs/{{arch}}-{{modality}}-{{target}}/model.pt",
        history=f"{ROOT}/runs/{{arch}}-{{modality}}-{{target}}/history.csv",
    log:
        f"{ROOT}/logs/train.{{arch}}-{{modality}}-{{target}}.log",
    benchmark:
        f"{ROOT}/benchmarks/train.{{arch}}-{{modality}}-{{target}}.tsv"
    params:
        dataset=lambda wc, input: Path(input.dataset).parent,
        out=lambda wc, output: Path(output.model).parent,
        config=config_hash("model", "modality", "target", "train", "dataset"),
        cmd=stage("train"),
    conda:
        CONDA_ENV
    threads: 2
    resources:
        gpu=1,
        mem_mb=8000,
        runtime=360,
    shell:
        "{params.cmd} model={wildcards.arch} modality={wildcards.modality} target={wildcards.target}"
        " train.dataset_dir={params.dataset} out_dir={params.out} > {log} 2>&1"
