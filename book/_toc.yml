format: jb-book
root: index
chapters:
  - file: 01_introduction
  - file: 02_data
  - file: 03_correspondences
  - file: 04_local_constraint
  - file: 05_global_constraint
  - file: 06_training
  - file: 07_results
  - file: 08_feature_space
  - file: 09_speed
  - file: 10_real_data
  - file: 11_your_object
  - file: install
  - file: paper_vs_code
  - file: api
  - file: notation
  - file: references
