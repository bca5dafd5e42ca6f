# a split of dataset.splits: the frames of its sessions, in the crop of the train split's labels
rule dataset:
    input:
        frames=lambda wc: [L.capture(s).frames_csv for s in split_sessions(wc.split)],
        labels=lambda wc: [L.labels(s) for s in split_sessions(wc.split)],
        train_labels=[L.labels(s) for s in split_sessions("train")],
        train_frames=[L.capture(s).frames_csv for s in split_sessions("train")],  # the camera of their pixels
        code=stage_code("dataset"),
    output:
        meta=L.dataset("{split}").meta,
        **{name: L.dataset("{split}").array(name) for name in DATASET_ARRAYS},  # all, for the cache to keep
    log:
        L.log("dataset", "{split}"),
    benchmark:
        L.benchmark("dataset", "{split}")
    params:
        session=lambda wc: split_sessions(wc.split)[0],
        out=lambda wc, output: study_path(Path(output.meta).parent),
        config=job_config("dataset"),
        cmd=stage("dataset"),
    conda:
        CONDA_ENV
    resources:
        mem_mb=4000,
        runtime=60,
    shell:
        "{params.cmd} session={params.session} dataset.split={wildcards.split} out_dir={params.out} > {log} 2>&1"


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
        dataset=lambda wc, input: study_path(Path(input.dataset).parent),
        out=lambda wc, output: study_path(Path(output.model).parent),
        config=job_config("train"),
        cmd=stage("train"),
    conda:
        CONDA_ENV
    threads: CFG.grid.threads
    resources:
        gpu=1,
        mem_mb=8000,
        runtime=360,
    shell:
        "{params.cmd} model={wildcards.arch} modality={wildcards.modality} target={wildcards.target}"
        " train.dataset_dir={params.dataset} out_dir={params.out} > {log} 2>&1"
