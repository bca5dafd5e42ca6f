rule dataset:
    input:
        frames=L.capture("{session}").frames_csv,
        labels=L.labels("{session}"),
        train_labels=L.labels("train"),
        code=stage_code("dataset"),
    output:
        meta=L.dataset("{session}").meta,
    log:
        L.log("dataset", "{session}"),
    benchmark:
        L.benchmark("dataset", "{session}")
    params:
        capture=lambda wc, input: Path(input.frames).parent,
        out=lambda wc, output: Path(output.meta).parent,
        config=job_config("dataset"),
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
        dataset=L.dataset("train").meta,
        code=stage_code("train"),
    output:
        model=L.run(RUN).model,
        history=L.run(RUN).history,
        summary=L.run(RUN).summary,
    log:
        L.log("train", RUN),
    benchmark:
        L.benchmark("train", RUN)
    params:
        dataset=lambda wc, input: Path(input.dataset).parent,
        out=lambda wc, output: Path(output.model).parent,
        config=job_config("train"),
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
