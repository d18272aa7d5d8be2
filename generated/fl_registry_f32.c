#include "fl_registry_f32.h"

const fl_function_entry fl_registry_f32[] = {
  {"fl32_step_learning_1", fl32_step_learning_1, fl32_step_learning_1_work, fl32_step_learning_1_n_in, fl32_step_learning_1_n_out, fl32_step_learning_1_sparsity_in, fl32_step_learning_1_sparsity_out},
  {"fl32_step_learning_2", fl32_step_learning_2, fl32_step_learning_2_work, fl32_step_learning_2_n_in, fl32_step_learning_2_n_out, fl32_step_learning_2_sparsity_in, fl32_step_learning_2_sparsity_out},
  {"fl32_step_learning_3", fl32_step_learning_3, fl32_step_learning_3_work, fl32_step_learning_3_n_in, fl32_step_learning_3_n_out, fl32_step_learning_3_sparsity_in, fl32_step_learning_3_sparsity_out},
  {"fl32_step_learning_4", fl32_step_learning_4, fl32_step_learning_4_work, fl32_step_learning_4_n_in, fl32_step_learning_4_n_out, fl32_step_learning_4_sparsity_in, fl32_step_learning_4_sparsity_out},
  {"fl32_step_learning_5", fl32_step_learning_5, fl32_step_learning_5_work, fl32_step_learning_5_n_in, fl32_step_learning_5_n_out, fl32_step_learning_5_sparsity_in, fl32_step_learning_5_sparsity_out},
  {"fl32_step_experience_1", fl32_step_experience_1, fl32_step_experience_1_work, fl32_step_experience_1_n_in, fl32_step_experience_1_n_out, fl32_step_experience_1_sparsity_in, fl32_step_experience_1_sparsity_out},
  {"fl32_step_experience_2", fl32_step_experience_2, fl32_step_experience_2_work, fl32_step_experience_2_n_in, fl32_step_experience_2_n_out, fl32_step_experience_2_sparsity_in, fl32_step_experience_2_sparsity_out},
  {"fl32_step_experience_3", fl32_step_experience_3, fl32_step_experience_3_work, fl32_step_experience_3_n_in, fl32_step_experience_3_n_out, fl32_step_experience_3_sparsity_in, fl32_step_experience_3_sparsity_out},
  {"fl32_step_experience_4", fl32_step_experience_4, fl32_step_experience_4_work, fl32_step_experience_4_n_in, fl32_step_experience_4_n_out, fl32_step_experience_4_sparsity_in, fl32_step_experience_4_sparsity_out},
  {"fl32_step_experience_5", fl32_step_experience_5, fl32_step_experience_5_work, fl32_step_experience_5_n_in, fl32_step_experience_5_n_out, fl32_step_experience_5_sparsity_in, fl32_step_experience_5_sparsity_out},
  {"fl32_message", fl32_message, fl32_message_work, fl32_message_n_in, fl32_message_n_out, fl32_message_sparsity_in, fl32_message_sparsity_out},
  {"fl32_leader_step", fl32_leader_step, fl32_leader_step_work, fl32_leader_step_n_in, fl32_leader_step_n_out, fl32_leader_step_sparsity_in, fl32_leader_step_sparsity_out},
  {"fl32_leader_message", fl32_leader_message, fl32_leader_message_work, fl32_leader_message_n_in, fl32_leader_message_n_out, fl32_leader_message_sparsity_in, fl32_leader_message_sparsity_out},
};
const int fl_registry_f32_size = 13;
